"""One result: every field of a batch entry is a field of a single run's Result, with the same value."""

import dataclasses

import numpy as np
import pytest

import hierflat as hf
from hierflat.engine import BatchResult
from hierflat.noise import UniformNoise
from hierflat.status import Status

_NOT_PER_RUN = {"wall_time", "integration_time", "method", "state_names", "input_names"}


@pytest.mark.parametrize("name", ["two_level", "three_level"])
def test_a_batch_entry_and_a_single_run_have_the_same_fields_and_values(name):
    b = hf.load_scenarios("paper_quadrotor")[name].build()
    noise = UniformNoise(0.01, rate=20.0, seed=3)
    single = hf.simulate(b.plant, b.controller, b.x0, (0.0, 5.0), noise=noise)
    batch = hf.simulate_batch(b.plant, [hf.RunSpec(b.controller, b.x0, noise=noise)], (0.0, 5.0))
    for f in dataclasses.fields(BatchResult):
        if f.name in _NOT_PER_RUN:
            continue
        assert hasattr(single, f.name), f"Result lacks {f.name}"
        mine, theirs = getattr(single, f.name), getattr(batch, f.name)[0]
        if isinstance(theirs, (Status, str)):
            assert mine == theirs, f.name
            continue
        mine = np.nan if mine is None else mine
        np.testing.assert_allclose(np.asarray(theirs, float), np.asarray(mine, float), atol=1e-9, err_msg=f.name)
    assert batch.state_names == single.state_names and batch.input_names == single.input_names
    import pickle

    back = pickle.loads(pickle.dumps(batch))  # (to a worker process and back: still read-only)
    np.testing.assert_array_equal(back.x_final, batch.x_final)
    with pytest.raises(ValueError):
        back.max_output_error[0] = 0.0


def test_every_status_carries_its_meaning():
    assert {s.meaning for s in Status} and all(s.meaning for s in Status)
    assert "nothing about the closed loop" in Status.INTEGRATOR_FAILED.meaning


@pytest.mark.parametrize("noise", [None, UniformNoise(0.01, rate=20.0, seed=3)])
def test_a_compiled_result_is_read_only_all_the_way_and_behaves_as_one_built_by_hand(noise):
    """The compiled engine builds its Result without __init__'s copies: it must hold the same guarantees."""
    import pickle

    from hierflat.sim.result import Result, frozen_all_the_way

    b = hf.load_scenarios("paper_quadrotor")["two_level"].build()
    for _ in range(2):  # (the second run takes the prepared path when noise-free)
        res = hf.simulate(b.plant, b.controller, b.x0, (0.0, 2.0), t_eval=21, noise=noise)
    assert res.method.startswith("compiled")
    arrays = {f.name: getattr(res, f.name) for f in dataclasses.fields(Result)}
    arrays = {k: v for k, v in arrays.items() if isinstance(v, np.ndarray)}
    assert {"t", "x", "y", "eta", "xi", "w", "w_ext", "output_error", "controller_states"} <= set(arrays)
    for name, a in arrays.items():
        assert a.dtype == np.float64 and frozen_all_the_way(a), name
        with pytest.raises(ValueError):
            a.flat[0] = 1.0
        with pytest.raises(ValueError):
            a.setflags(write=True)  # (not even on purpose)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.bound = 0.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        res.units["x"] = "ft"  # type: ignore[index]
    assert res.units["x"] == "m"
    rebuilt = dataclasses.replace(res)  # through __init__: equal in every compared field
    for f in dataclasses.fields(Result):
        if f.compare:
            mine, theirs = getattr(res, f.name), getattr(rebuilt, f.name)
            if isinstance(mine, np.ndarray):
                np.testing.assert_array_equal(mine, theirs)
            else:
                assert mine == theirs, f.name
    back = pickle.loads(pickle.dumps(res))
    np.testing.assert_array_equal(back.x, res.x)
    assert all(frozen_all_the_way(getattr(back, k)) for k in arrays)  # (read-only again after unpickling)
    assert back.bound == res.bound and back.status is res.status and back.summary() == res.summary()
    assert dict(back.units) == dict(res.units)
    ref = hf.simulate(b.plant, b.controller, b.x0, (0.0, 2.0), t_eval=21, noise=noise, method="RK45")
    assert pickle.loads(pickle.dumps(ref)).units == ref.units  # (a Result built by __init__ pickles too)
    for k in ("x", "w", "output_error"):
        with pytest.raises(ValueError):
            getattr(ref, k).setflags(write=True)
    with pytest.raises(TypeError, match="missing fields"):
        Result._of_engine(t=res.t)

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


def test_every_status_carries_its_meaning():
    assert {s.meaning for s in Status} and all(s.meaning for s in Status)
    assert "nothing about the closed loop" in Status.INTEGRATOR_FAILED.meaning

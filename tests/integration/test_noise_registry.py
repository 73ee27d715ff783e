"""A noise model of one's own: one class, registered, used by simulate, simulate_batch, scenario files and sweeps."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest
import yaml
from sweep_rows import rows_of  # run_key -> row (without the wall time)

import hierflat
from hierflat.engine import RunSpec, simulate_batch
from hierflat.noise import (
    NoiseModel,
    NoiseParameter,
    SampledNoise,
    UniformNoise,
    noise_class,
    noise_from_data,
    noise_kinds,
    noise_schedule,
    register_noise,
    schedule_bytes,
)
from hierflat.scenario import Scenario, ScenarioError, load_scenarios
from hierflat.sweeps import load_sweep, sweep


@register_noise
@dataclass(frozen=True)
class SineBias(SampledNoise):
    """A sinusoidal bias ``magnitude * sin(2 pi frequency t + phase)``, sampled at ``rate`` Hz and held."""

    kind: ClassVar[str] = "sine_bias"
    parameters: ClassVar[tuple[NoiseParameter, ...]] = (
        NoiseParameter("magnitude", "size"),
        NoiseParameter("frequency", "positive"),
        NoiseParameter("phase", "number", 0.0),
        NoiseParameter("rate", "positive", 100.0),
    )
    magnitude_parameter: ClassVar[str] = "magnitude"

    magnitude: float
    frequency: float
    phase: float = 0.0
    rate: float = 100.0

    def samples(self, times, nm):
        wave = np.sin(2.0 * np.pi * self.frequency * times + self.phase)
        return wave[:, None] * np.broadcast_to(np.asarray(self.magnitude, dtype=float), (nm,))


@register_noise
@dataclass(frozen=True)
class DelayedBias(NoiseModel):
    """A bias ``amplitude`` on every measured state from ``t_on`` on (zero before): its size is ``amplitude``."""

    kind: ClassVar[str] = "delayed_bias"
    parameters: ClassVar[tuple[NoiseParameter, ...]] = (
        NoiseParameter("amplitude", "offset"),
        NoiseParameter("t_on", "number", 0.0),
    )
    magnitude_parameter: ClassVar[str] = "amplitude"

    amplitude: float | tuple[float, ...]
    t_on: float = 0.0

    def schedule(self, n, t0, tf, mask=None, *, memory_limit=None):
        mask = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        t_on = min(max(self.t_on, t0), tf)
        off = np.zeros((2, n))
        off[1, mask] = np.broadcast_to(np.asarray(self.amplitude, dtype=float), (int(mask.sum()),))
        return np.array([t0, t_on, tf]), off


#: Cheap runs: the paper's two-level scenario over 2 s, 21 output times.
SHORT = dict(t_span=[0.0, 2.0], solver={"method": "auto", "rtol": 1e-6, "atol": 1e-8, "t_eval": 21})
SINE = {"kind": "sine_bias", "magnitude": 0.05, "frequency": 2.0, "rate": 50}


@pytest.fixture(scope="module")
def base():
    return load_scenarios("paper_quadrotor")["two_level"].with_changes(**SHORT)


@pytest.fixture(scope="module")
def cache():
    return {}


@pytest.fixture(scope="module")
def built(base, cache):
    return base.build(cache)


def run(built, noise, **kw):
    """``hierflat.simulate`` with the scenario's plant, controller and solver options and ``noise``."""
    options = {**built.simulate_kwargs, "noise": noise, **kw}
    return hierflat.simulate(built.plant, built.controller, built.x0, built.t_span, **options)


# ----------------------------------------------------------------------------------- the model
def test_the_schedule_is_the_sine_sampled_and_held_on_the_measured_states():
    nz = SineBias(0.2, 1.5, phase=0.3, rate=10.0)
    mask = np.array([True, True, False, True])
    breaks, off = noise_schedule(nz, 4, 0.0, 2.0, mask)
    expected = np.arange(21) / 10.0
    expected[-1] = 2.0
    np.testing.assert_array_equal(breaks, expected)
    wave = 0.2 * np.sin(2.0 * np.pi * 1.5 * expected[:-1] + 0.3)
    for j in np.flatnonzero(mask):
        np.testing.assert_allclose(off[:, j], wave, rtol=0, atol=1e-15)
    assert not off[:, ~mask].any()
    assert schedule_bytes(nz, 4, 0.0, 2.0) == 8.0 * 21 + 8.0 * 20 * 4
    assert nz.describe() == "sine_bias noise (magnitude=0.2, frequency=1.5, phase=0.3, rate=10.0)"


def test_data_form_round_trip_and_defaults():
    nz = SineBias(0.05, 2.0, rate=50.0)
    assert nz.to_data() == {"kind": "sine_bias", "magnitude": 0.05, "frequency": 2.0, "phase": 0.0, "rate": 50.0}
    assert noise_from_data(nz.to_data()) == nz
    assert noise_from_data(SINE) == nz  # phase takes its default, rate 50 becomes 50.0
    assert noise_class("sine_bias") is SineBias and "sine_bias" in noise_kinds()
    assert noise_kinds()[:3] == ("constant", "uniform", "gaussian")
    with pytest.raises(ValueError, match=r"noise kind 'sine_bias': missing required field 'frequency'"):
        noise_from_data({"kind": "sine_bias", "magnitude": 0.1})
    with pytest.raises(ValueError, match=r"unknown field 'freq'; allowed: kind, magnitude, frequency, phase, rate"):
        noise_from_data({"kind": "sine_bias", "magnitude": 0.1, "freq": 2.0})


# ----------------------------------------------------------------------------------- simulate and simulate_batch
def test_simulate_runs_the_model(built):
    nz = SineBias(0.05, 2.0, rate=50.0)
    res = run(built, nz)
    clean = run(built, None)
    assert res.ok and res.noise == nz.describe()
    assert res.max_output_error != clean.max_output_error and not np.array_equal(res.x, clean.x)
    # zero amplitude: the same sample instants as uniform noise of size zero, the same run to the bit
    np.testing.assert_array_equal(run(built, SineBias(0.0, 2.0, rate=50.0)).x, run(built, UniformNoise(0.0, 50.0)).x)
    scipy = run(built, nz, method="RK45", rtol=1e-9, atol=1e-11)
    assert scipy.ok and scipy.max_output_error == pytest.approx(res.max_output_error, rel=1e-4)


def test_simulate_batch_runs_the_model(built):
    noises = [SineBias(0.05, 2.0, rate=50.0), SineBias(0.1, 0.5, phase=1.0, rate=20.0)]
    out = simulate_batch(
        built.plant, [RunSpec(built.controller, built.x0, noise=nz) for nz in noises], built.t_span, t_eval=21
    )
    for i, nz in enumerate(noises):
        res = run(built, nz, method="compiled")
        assert out.status[i] is res.status
        assert out.max_output_error[i] == pytest.approx(res.max_output_error, abs=1e-8)
        assert out.final_output_error[i] == pytest.approx(res.final_output_error, abs=1e-8)


def test_a_malformed_schedule_of_a_model_is_refused():
    @dataclass(frozen=True)
    class Wrong(NoiseModel):
        kind: ClassVar[str] = "wrong"
        parameters: ClassVar[tuple[NoiseParameter, ...]] = (NoiseParameter("value", "offset"),)
        magnitude_parameter: ClassVar[str] = "value"
        value: float
        shape: tuple = (1, 2)

        def schedule(self, n, t0, tf, mask=None, *, memory_limit=None):
            return np.array([t0, tf]), np.full(self.shape, self.value)

    with pytest.raises(ValueError, match=r"expected offsets of shape \(1, 3\) .* got \(1, 2\)"):
        noise_schedule(Wrong(0.1), 3, 0.0, 1.0)
    with pytest.raises(ValueError, match="offsets are not all finite"):
        noise_schedule(Wrong(math.nan, shape=(1, 3)), 3, 0.0, 1.0)
    with pytest.raises(TypeError, match="registered NoiseModel subclass"):
        noise_schedule(object(), 3, 0.0, 1.0)


# ----------------------------------------------------------------------------------- scenario dicts and YAML
def test_a_scenario_dict_and_a_yaml_file_name_the_model_by_its_kind(base, cache, built, tmp_path):
    nz = SineBias(0.05, 2.0, rate=50.0)
    data = {**base.to_dict(), "noise": SINE}
    sc = Scenario.from_dict("sine", data)
    assert dict(sc.noise) == nz.to_data()
    assert base.with_changes(noise=nz).noise == sc.noise
    assert sc.to_dict()["noise"] == nz.to_data()
    b = sc.build(cache)
    assert b.simulate_kwargs["noise"] == nz
    res = b.run()
    assert res.noise == nz.describe()
    np.testing.assert_array_equal(res.x, run(built, nz).x)
    path = tmp_path / "sine.yaml"
    path.write_text(yaml.safe_dump({"scenarios": {"sine": data}}), encoding="utf-8")
    loaded = load_scenarios(path)["sine"]
    assert loaded.noise == sc.noise
    np.testing.assert_array_equal(loaded.build(cache).run().x, res.x)


@pytest.mark.parametrize(
    "noise, match",
    [
        ({"kind": "sine_bias", "magnitude": 0.1}, r"noise\.frequency: missing required field; expected a positive"),
        ({**SINE, "magnitude": -0.1}, r"noise\.magnitude: expected a number >= 0"),
        ({**SINE, "frequency": 0.0}, r"noise\.frequency: expected a positive number"),
        ({**SINE, "freq": 1.0}, r"noise\.freq: unknown field for noise kind 'sine_bias'; did you mean 'frequency'"),
    ],
    ids=["missing", "negative", "zero frequency", "typo"],
)
def test_the_fields_of_the_model_are_checked_in_a_scenario(base, noise, match):
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict("s", {**base.to_dict(), "noise": noise})


def test_an_unknown_kind_is_refused_with_the_known_kinds(base):
    with pytest.raises(ScenarioError, match=r"noise\.kind: expected a noise kind, one of 'constant', 'uniform'") as e:
        Scenario.from_dict("s", {**base.to_dict(), "noise": {"kind": "white", "std": 0.1}})
    assert "'gaussian'" in str(e.value) and "'sine_bias'" in str(e.value)
    with pytest.raises(ValueError, match=r"unknown noise kind 'white'; known kinds: constant, uniform, gaussian") as e:
        noise_from_data({"kind": "white", "std": 0.1})
    assert "sine_bias" in str(e.value) and "register_noise" in str(e.value)
    with pytest.raises(ValueError, match=r"noise_kind': values must be one of none, constant, uniform, gaussian") as e:
        sweep(base, {"noise_kind": ["white"]}, out="never.csv", progress=False)
    assert "sine_bias" in str(e.value)


# ----------------------------------------------------------------------------------- sweeps
def test_a_sweep_varies_the_model(base, cache, built, tmp_path):
    sine_base = base.with_changes(noise=SINE)
    out = tmp_path / "sine.csv"
    res = sweep(sine_base, {"noise_magnitude": [0.0, 0.05, 0.1], "noise_rate": [20.0, 50.0]}, out=out,
                executor="batch", progress=False, cache=cache)  # fmt: skip
    assert res.computed == 6 and res.failed == 0
    df = load_sweep(out)
    row = df[(df["noise_magnitude"] == 0.05) & (df["noise_rate"] == 50.0)].iloc[0]
    ref = run(built, SineBias(0.05, 2.0, rate=50.0))  # the base's frequency, the grid's magnitude and rate
    assert row["status"] == ref.status.value
    assert row["max_error"] == pytest.approx(ref.max_output_error, abs=1e-12)
    assert row["final_error"] == pytest.approx(ref.final_output_error, abs=1e-12)
    # a whole specification as a grid value
    spec = {"kind": "sine_bias", "magnitude": 0.1, "frequency": 0.5, "phase": 1.0, "rate": 20.0}
    out2 = tmp_path / "spec.csv"
    sweep(base, {"noise": [None, spec]}, out=out2, executor="batch", progress=False, cache=cache)
    df2 = load_sweep(out2)
    assert len(df2) == 2 and set(df2["status"]) == {"ok"}
    ref2 = run(built, SineBias(0.1, 0.5, phase=1.0, rate=20.0))
    spec_row = df2[df2["noise"].notna()].iloc[0]  # the run of the specification (the other has no noise)
    assert spec_row["max_error"] == pytest.approx(ref2.max_output_error, abs=1e-12)
    # from a base without this kind, its required parameters are missing: a bad grid, refused before running
    with pytest.raises(ValueError, match=r"grid parameters .*missing required field 'frequency'"):
        sweep(base, {"noise_kind": ["sine_bias"], "noise_magnitude": [0.1]}, out=tmp_path / "x.csv", progress=False)
    assert not (tmp_path / "x.csv").exists()


def test_worker_processes_know_the_model(base, cache, tmp_path):
    sine_base = base.with_changes(noise=SINE)
    grid = {"noise_magnitude": [0.0, 0.05]}
    here, there = tmp_path / "here.csv", tmp_path / "there.csv"
    sweep(sine_base, grid, out=here, executor="batch", progress=False, cache=cache)
    res = sweep(sine_base, grid, out=there, executor="processes", workers=1, progress=False)
    assert res.computed == 2 and res.failed == 0
    assert rows_of(there) == rows_of(here)


# ----------------------------------------------------------------------------------- registration
def test_registration_is_checked():
    assert register_noise(SineBias) is SineBias  # registering it again changes nothing

    @dataclass(frozen=True)
    class Other(SineBias):
        pass

    with pytest.raises(ValueError, match=r"noise kind 'sine_bias' is already registered .*replace=True"):
        register_noise(Other)

    @dataclass(frozen=True)
    class Fake(SineBias):
        kind: ClassVar[str] = "uniform"

    with pytest.raises(ValueError, match="is the kind of a shipped model"):
        register_noise(Fake, replace=True)

    @dataclass(frozen=True)
    class NoAmplitude(SineBias):
        kind: ClassVar[str] = "no_amplitude"
        magnitude_parameter: ClassVar[str] = "size"

    with pytest.raises(ValueError, match="magnitude_parameter must name the parameter that sets its size"):
        register_noise(NoAmplitude)

    @dataclass(frozen=True)
    class Shadowing(SineBias):
        kind: ClassVar[str] = "shadowing"
        parameters: ClassVar[tuple[NoiseParameter, ...]] = (NoiseParameter("parameters", "size"),)
        magnitude_parameter: ClassVar[str] = "parameters"

    with pytest.raises(ValueError, match="'parameters' is an attribute of every noise model"):
        register_noise(Shadowing)

    @dataclass(frozen=True)
    class BadKind(SineBias):
        kind: ClassVar[str] = "none"

    with pytest.raises(ValueError, match="other than 'none'"):
        register_noise(BadKind)
    with pytest.raises(TypeError, match="subclass of hierflat.noise.NoiseModel"):
        register_noise(dict)
    with pytest.raises(ValueError, match="form must be one of"):
        NoiseParameter("x", "vector")
    assert noise_class("sine_bias") is SineBias and "no_amplitude" not in noise_kinds()


# ----------------------------------------------------------------------------------- a size parameter of another name
def test_a_model_whose_size_is_called_amplitude_builds_through_a_scenario(base, cache, built, tmp_path):
    data = {**base.to_dict(), "noise": {"kind": "delayed_bias", "amplitude": 0.05, "t_on": 1.0}}
    b = Scenario.from_dict("delayed", data).build(cache)
    nz = DelayedBias(0.05, t_on=1.0)
    assert b.simulate_kwargs["noise"] == nz
    res = b.run()
    assert res.ok and res.noise == nz.describe()
    np.testing.assert_array_equal(res.x, run(built, nz).x)
    clean = run(built, None)
    t_on = np.searchsorted(res.t, 1.0)  # the bias starts at t_on: the runs agree before it, not after
    np.testing.assert_allclose(res.x[:t_on], clean.x[:t_on], rtol=0, atol=1e-9)
    assert not np.allclose(res.x[t_on + 1 :], clean.x[t_on + 1 :], rtol=0, atol=1e-9)
    # one amplitude per measured state is accepted; another count is refused at the amplitude, naming the count
    n = built.plant.n
    per_state = {**data, "noise": {"kind": "delayed_bias", "amplitude": [0.05] * n, "t_on": 1.0}}
    np.testing.assert_array_equal(Scenario.from_dict("per_state", per_state).build(cache).run().x, res.x)
    wrong = {**data, "noise": {"kind": "delayed_bias", "amplitude": [0.05, 0.05]}}
    with pytest.raises(
        ScenarioError, match=rf"noise\.amplitude: has 2 entries; expected one number or one per measured state \({n}"
    ):
        Scenario.from_dict("wrong", wrong).build(cache)
    # a sweep's noise_magnitude sets the amplitude
    out = tmp_path / "delayed.csv"
    sweep(Scenario.from_dict("delayed", data), {"noise_magnitude": [0.0, 0.05]}, out=out, executor="batch",
          progress=False, cache=cache)  # fmt: skip
    df = load_sweep(out).sort_values("noise_magnitude")
    for (_, row), amplitude in zip(df.iterrows(), (0.0, 0.05)):
        ref = run(built, DelayedBias(amplitude, t_on=1.0))
        assert row["status"] == ref.status.value
        assert row["max_error"] == pytest.approx(ref.max_output_error, abs=1e-12)

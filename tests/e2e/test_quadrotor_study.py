"""The quadrotor study's experiments run as sweeps (each record is what the run gives, the sweep files are under
the results folder), and its definitions: stable runs, the limits, the bound of a run."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from hierflat.scenario import load_scenarios
from hierflat.studies.quadrotor import _claims, _common, errata
from hierflat.studies.report import Document

#: Small grids: λ that is afforded and one that is not, a bias that is tolerated and one that is not.
SETTINGS = _common.StudySettings(
    lambdas=(1, 5),
    magnitudes=(0.0, 0.4),
    map_lambdas=(1, 3),
    map_magnitudes=(0.0, 0.7),
    seeds=(0, 1),
)
#: The synthesized designs of the experiments: K from the LMIs, R of eq. (6).
SYNTH = {"K": "synthesize", "R": "min_gamma"}


@pytest.fixture(scope="module")
def scenarios():
    scen = load_scenarios("paper_quadrotor")
    return scen["two_level"], scen["three_level"]


@pytest.fixture(scope="module")
def ran(scenarios, tmp_path_factory):
    """Sections 4, 5 and 6 of the study with the small grids: (summary, report text, the study)."""
    out = tmp_path_factory.mktemp("study")
    two, three = scenarios
    s = _common.Study(out=out, two=two, three=three, st=SETTINGS, flight=flight_of(two))
    doc = Document("study")
    summary: dict = {}
    _claims.lambda_section(doc, summary, s)
    _claims.noise_section(doc, summary, s)
    _claims.map_section(doc, summary, s)
    doc.write(out)
    return summary, (out / "report.md").read_text(encoding="utf-8"), s


def flight_of(scenario) -> float:
    return float(np.linalg.norm(np.subtract(scenario.plan["zf"], scenario.plan["z0"], dtype=float)))


def run_alone(s, scenario, **changes) -> dict:
    """The record of one run simulated on its own, outside the sweep machinery."""
    return _common.run_record(scenario.with_changes(**changes).build(s.cache).run(), s.st, s.flight)


def same_record(swept: dict, alone: dict) -> None:
    """The sweep's record holds the run's numbers exactly (``max_thrust``: the largest |w1|)."""
    for key, value in swept.items():
        assert alone[key] == value or (value != value and alone[key] != alone[key]), key


def test_lambda_records_are_the_runs(ran, scenarios):
    summary, report, s = ran
    two, three = scenarios
    for label, base in (("two-level", two), ("three-level", three)):
        for cond, yaw in (("nominal (zero yaw)", 0.0), ("initial yaw 0.3 rad", 0.3)):
            entry = summary["lambda_affordability"][f"{label}/{cond}"]
            assert entry["sweep_file"] == f"sweeps/lambda_{label}.csv"
            for lam, swept in zip(SETTINGS.lambdas, entry["runs"]):
                x0 = list(base.x0)
                x0[3] = yaw
                same_record(swept, run_alone(s, base, decay=float(lam), x0=x0, **SYNTH))
    # the two-level design is afforded at λ = 1, not at 5 (the paper's claim)
    two_nom = summary["lambda_affordability"]["two-level/nominal (zero yaw)"]
    assert two_nom["largest_afforded"] == 1 and two_nom["first_failure"] == 5
    assert "`sweeps/lambda_two-level.csv` and `sweeps/lambda_three-level.csv`" in report
    assert (s.out / "lambda_sweep.png").stat().st_size > 10_000


def test_the_largest_lambda_under_each_limit_alone_is_what_the_runs_give(ran):
    summary, report, s = ran
    st = s.st
    for entry in summary["lambda_affordability"].values():
        for lim, best in entry["largest_afforded_per_limit"].items():
            ok = []
            for o in entry["runs"]:
                value = {"attitude": o["max_tilt"], "thrust": o["max_thrust"], "error": o["max_output_error"]}[lim]
                limit = {"attitude": st.attitude_limit, "thrust": st.thrust_limit,
                         "error": st.error_fraction * s.flight}[lim]  # fmt: skip
                ok.append(o["status"] == "ok" and value <= limit)
            expected = None
            for lam, good in zip(st.lambdas, ok):
                if not good:
                    break
                expected = lam
            assert best == expected, (lim, entry["runs"])
        # a largest λ at the top of the grid is printed as "≥" in the report
        assert entry["largest_is_grid_top"] == (entry["largest_afforded"] == max(st.lambdas))
    assert "≥ 5 (grid top)" in report  # the tilt alone affords λ = 5 for the three-level design


def test_noise_records_are_the_runs(ran, scenarios):
    summary, report, s = ran
    two, _ = scenarios
    data = summary["noise_tolerance"]
    sc0 = two.with_changes(decay=1.0, **SYNTH)
    bias = {"kind": "constant", "value": 0.4}
    const = data["two-level/constant bias"]
    assert const["paper_reading"] and const["sweep_file"] == "sweeps/noise_two-level_constant.csv"
    same_record(const["runs"][1], run_alone(s, sc0, noise=bias))
    comp = data["two-level/constant bias, compensator too"]
    assert comp["sweep_file"] == "sweeps/noise_two-level_constant_compensator.csv"
    same_record(comp["runs"][1], run_alone(s, sc0, noise=bias, noise_on_compensator=True))
    sampled = data["two-level/sampled uniform noise"]
    assert not sampled["paper_reading"] and sampled["verdict"].startswith("—")  # no verdict for another reading
    uniform = sampled["runs"][1]
    assert uniform["seeds"] == [0, 1]
    for seed, swept in zip((0, 1), uniform["runs"]):
        spec = {"kind": "uniform", "magnitude": 0.4, "rate": SETTINGS.noise_rate, "seed": seed}
        same_record(swept, run_alone(s, sc0, noise=spec))
    assert uniform["runs"][0] != uniform["runs"][1]  # the seeds give different runs
    assert "`sweeps/noise_three-level_sampled.csv`." in report
    # a verdict on the paper's reading compares the largest stable bias with the claim
    for entry in data.values():
        if entry["paper_reading"]:
            best = entry["largest_stable"]
            assert entry["verdict"].startswith("holds") == (best is not None and best >= entry["paper_claim"])


def test_the_certified_noise_stands_next_to_the_simulated_one(ran):
    """hierflat.robust's largest certified noise bound for each noise design, on the full model: a guarantee,
    checked on a biased run at half of it, and (honestly) far below the simulated tolerance."""
    summary, report, _ = ran
    for label in ("two-level", "three-level"):
        c = summary["noise_certified"][label]
        assert c["why"] is None and 0 < c["largest_certified"] < 0.1, (label, c)
        assert c["held_at_half"] and c["region_held_at_half"], (label, c)  # a biased run of half that size
        assert c["max_error_at_half"] <= c["bound_at_half"]
        entry = summary["noise_tolerance"][f"{label}/constant bias"]
        assert entry["largest_certified"] == c["largest_certified"]
        assert summary["noise_tolerance"][f"{label}/constant bias, compensator too"]["largest_certified"] is None
    assert "**Certified, not only simulated.**" in report and "| largest certified |" in report


def test_map_values_are_the_runs_and_the_sweep_files_hold_them(ran, scenarios):
    summary, _, s = ran
    two, three = scenarios
    for label, base in (("two-level", two), ("three-level", three)):
        entry = summary["stability_map"][label]
        for i, lam in enumerate(SETTINGS.map_lambdas):
            for j, a in enumerate(SETTINGS.map_magnitudes):
                noise = {"kind": "constant", "value": a} if a else None
                alone = run_alone(s, base, decay=float(lam), noise=noise, **SYNTH)
                assert entry["why"][i][j] == alone["why"]
                value = entry["max_output_error"][i, j]
                assert value == alone["max_output_error"] if alone["stable"] else value != value
        with open(s.out / entry["sweep_file"], newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == 4 and {r["architecture"] for r in rows} == {label}
    for stem in ("stability_map", "noise_sweep"):
        assert (s.out / f"{stem}.png").stat().st_size > 10_000
        assert (s.out / f"{stem}.pdf").read_bytes().startswith(b"%PDF")
        assert "<svg" in (s.out / f"{stem}.svg").read_text(encoding="utf-8")


def test_a_run_is_stable_only_within_every_limit():
    st = _common.StudySettings()
    flight = 8.0
    ok = dict(status="ok", tilt=0.1, thrust=10.0, err=1.0)
    assert _common.stability_verdict(*ok.values(), st, flight) == (True, "ok")
    assert _common.stability_verdict("diverged", 0.1, 10.0, 1.0, st, flight) == (False, "diverged")
    assert _common.stability_verdict("ok", math.pi / 2 + 1e-9, 10.0, 1.0, st, flight) == (False, "attitude")
    assert _common.stability_verdict("ok", 0.1, 2 * 9.81 + 1e-9, 1.0, st, flight) == (False, "thrust")
    assert _common.stability_verdict("ok", 0.1, 10.0, 0.25 * flight + 1e-9, st, flight) == (False, "error")
    assert _common.stability_verdict("ok", math.nan, 10.0, 1.0, st, flight) == (False, "attitude")  # NaN is not within
    # the limit broken by the largest factor names the failure (a run 10⁵ m off the plan fails on its error)
    assert _common.stability_verdict("ok", 1.6, 10.0, 1e5, st, flight) == (False, "error")
    assert _common.stability_verdict("ok", 3.0, 25.0, 1.0, st, flight) == (False, "attitude")  # 1.9x vs 1.27x
    with pytest.raises(ValueError, match="thrust_limit must be a finite number > 0"):
        _common.StudySettings(thrust_limit=0.0)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("lambdas", (), "must be a non-empty sequence"),
        ("lambdas", "13", "must be a non-empty sequence"),
        ("lambdas", None, "must be a non-empty sequence"),
        ("lambdas", (-1.0, 3.0), r"lambdas entry must be a finite number > 0"),
        ("lambdas", (float("nan"),), r"lambdas entry must be a finite number > 0"),
        ("magnitudes", (-0.5, 0.1), "magnitudes, which must be >= 0"),
        ("seeds", (0.5,), "seeds entry must be an integer >= 0"),
        ("attitude_limit", True, "attitude_limit must be a finite number > 0"),
        ("yaw_reference", float("nan"), "yaw_reference must be a finite number"),
    ],
)
def test_settings_refuse_what_is_not_a_grid_or_a_limit(field, value, message):
    with pytest.raises(ValueError, match=message):
        _common.StudySettings(**{field: value})


def test_settings_sort_the_grids_and_accept_numpy_numbers():
    st = _common.StudySettings(lambdas=(20, 5, 4, 5), magnitudes=(0.2, 0.0), thrust_limit=np.float32(20.0))
    assert st.lambdas == (4.0, 5.0, 20.0) and st.magnitudes == (0.0, 0.2) and st.thrust_limit == 20.0


def test_a_second_study_in_the_same_folder_writes_its_files_anew(scenarios, tmp_path):
    two, three = scenarios
    for lambdas in ((1, 5), (3,)):
        s = _common.Study(out=tmp_path, two=two, three=three, st=_common.StudySettings(lambdas=lambdas),
                         flight=flight_of(two))  # fmt: skip
        _claims.lambda_section(Document("x"), {}, s)
    with open(tmp_path / "sweeps" / "lambda_two-level.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(float(r["decay"]) for r in rows) == [3.0, 3.0]  # the two yaw conditions of λ = 3 only


def test_printed_digits_tell_rounding_from_truncation():
    d = errata.printed_digits(["a", "b", "c", "d"], ["0.02", "-0.09", "8", "-8.82"], [0.0199, -0.0998, 8.0, -8.8152])
    assert d.rounded == (True, False, True, True) and d.truncated == (False, True, True, False)
    assert d.deciding == (0, 1, 3) and d.rounded_only == (0, 3) and d.truncated_only == (1,)
    assert d.at_printed_digits(1, "round") == "-0.10" and d.at_printed_digits(1, "truncate") == "-0.09"


def test_the_printed_tracking_law_is_unstable_and_the_intended_one_is_not():
    law = errata.tracking_law_index([40, 70, 50, 12])
    assert law.intended_stable and not law.printed_stable
    # the printed polynomial has no s³ term: its roots sum to zero, so some root has a non-negative real part
    assert abs(sum(law.printed_roots)) < 1e-9
    np.testing.assert_allclose(np.poly(law.intended_roots).real, [1, 12, 50, 70, 40], rtol=1e-10)

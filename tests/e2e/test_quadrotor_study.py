"""The quadrotor study's experiments (sections 4-6) run as sweeps: each record is what the run gives, and the
sweep files are under the results folder."""

from __future__ import annotations

import csv

import pytest

from hierflat.scenario import load_scenarios
from hierflat.studies import quadrotor as study
from hierflat.studies.report import Document

#: Small grids: λ that is afforded and one that is not, a bias that is tolerated and one that is not.
SETTINGS = study.StudySettings(
    lambdas=(1, 5),
    magnitudes=(0.0, 0.4),
    map_lambdas=(1, 3),
    map_magnitudes=(0.0, 0.7),
    seeds=(0, 1),
)


@pytest.fixture(scope="module")
def scenarios():
    scen = load_scenarios("paper_quadrotor")
    return scen["two_level"], scen["three_level"]


@pytest.fixture(scope="module")
def cache():
    return {}


@pytest.fixture(scope="module")
def ran(scenarios, cache, tmp_path_factory):
    """Sections 4, 5 and 6 of the study with the small grids: (summary, report text, results folder)."""
    out = tmp_path_factory.mktemp("study")
    two, three = scenarios
    doc = Document("study")
    summary: dict = {}
    study._lambda_section(doc, summary, out, two, three, cache, SETTINGS)
    study._noise_section(doc, summary, out, two, three, cache, SETTINGS)
    study._map_section(doc, summary, out, two, three, cache, SETTINGS)
    doc.write(out)
    return summary, (out / "report.md").read_text(encoding="utf-8"), out


def run_alone(scenario, cache, **changes) -> dict:
    """The record of one run simulated on its own, as the study did before its experiments were sweeps."""
    return study._outcome(scenario.with_changes(**changes).build(cache).run(), SETTINGS)


def same_record(swept: dict, alone: dict) -> None:
    """The sweep's record holds the run's numbers exactly (``max_thrust``: the largest |w1|, w1 > 0 here)."""
    for key, value in swept.items():
        assert alone[key] == value or (value != value and alone[key] != alone[key]), key


def test_lambda_records_are_the_runs(ran, scenarios, cache):
    summary, report, out = ran
    two, three = scenarios
    for label, base in (("two-level", two), ("three-level", three)):
        for cond, yaw in (("nominal (zero yaw)", 0.0), ("initial yaw 0.3 rad", 0.3)):
            entry = summary["lambda_affordability"][f"{label}/{cond}"]
            assert entry["sweep_file"] == f"sweeps/lambda_{label}.csv"
            for lam, swept in zip(SETTINGS.lambdas, entry["runs"]):
                x0 = list(base.x0)
                x0[3] = yaw
                same_record(swept, run_alone(base, cache, decay=float(lam), K="synthesize", x0=x0))
    # the two-level design is afforded at λ = 1, not at 5 (the paper's claim), the three-level one at both
    assert summary["lambda_affordability"]["two-level/nominal (zero yaw)"]["largest_afforded"] == 1
    assert summary["lambda_affordability"]["three-level/nominal (zero yaw)"]["first_failure"] is None
    assert "`sweeps/lambda_two-level.csv` and `sweeps/lambda_three-level.csv`" in report


def test_noise_records_are_the_runs(ran, scenarios, cache):
    summary, report, _ = ran
    two, _ = scenarios
    data = summary["noise_tolerance"]
    sc0 = two.with_changes(decay=1.0, K="synthesize")
    bias = {"kind": "constant", "value": 0.4}
    same_record(data["two-level/constant"]["runs"][1], run_alone(sc0, cache, noise=bias))
    comp = data["two-level/constant, compensator too"]
    assert comp["sweep_file"] == "sweeps/noise_two-level_compensator.csv"
    same_record(comp["runs"][1], run_alone(sc0, cache, noise=bias, noise_on_compensator=True))
    uniform = data["two-level/uniform"]["runs"][1]
    assert uniform["seeds"] == [0, 1]
    for seed, swept in zip((0, 1), uniform["runs"]):
        spec = {"kind": "uniform", "magnitude": 0.4, "rate": SETTINGS.noise_rate, "seed": seed}
        same_record(swept, run_alone(sc0, cache, noise=spec))
    assert uniform["runs"][0] != uniform["runs"][1]  # the seeds give different runs
    # no noise: one run, the same for every seed
    assert data["two-level/uniform"]["runs"][0]["runs"][0] == data["two-level/uniform"]["runs"][0]["runs"][1]
    assert "`sweeps/noise_three-level_compensator.csv`." in report


def test_map_values_are_the_runs_and_the_sweep_files_hold_them(ran, scenarios, cache):
    summary, _, out = ran
    two, three = scenarios
    for label, base in (("two-level", two), ("three-level", three)):
        entry = summary["stability_map"][label]
        for i, lam in enumerate(SETTINGS.map_lambdas):
            for j, a in enumerate(SETTINGS.map_magnitudes):
                noise = {"kind": "constant", "value": a} if a else None
                alone = run_alone(base, cache, decay=float(lam), K="synthesize", noise=noise)
                assert entry["why"][i][j] == alone["why"]
                value = entry["max_output_error"][i, j]
                assert value == alone["max_output_error"] if alone["stable"] else value != value
        with open(out / entry["sweep_file"], newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == 4 and {r["architecture"] for r in rows} == {label}
    assert (out / "stability_map.png").stat().st_size > 10_000


def test_a_second_study_in_the_same_folder_writes_its_files_anew(scenarios, cache, tmp_path):
    two, three = scenarios
    for lambdas in ((1, 5), (3,)):
        settings = study.StudySettings(lambdas=lambdas)
        study._lambda_section(Document("x"), {}, tmp_path, two, three, cache, settings)
    with open(tmp_path / "sweeps" / "lambda_two-level.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(float(r["decay"]) for r in rows) == [3.0, 3.0]  # the two yaw conditions of λ = 3 only

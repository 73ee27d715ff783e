"""The main job: `hierflat reproduce quadrotor --quick` writes its outputs, and they hold up."""

import json
import subprocess
import sys

import pytest

from hierflat.cli import main


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    readme = out / "README.md"
    readme.write_text("intro\n<!-- headline:start -->\nold\n<!-- headline:end -->\nrest\n")
    code = main(["reproduce", "quadrotor", "--quick", "--out", str(out), "--readme", str(readme)])
    return code, out, readme


def test_reproduce_quick_writes_every_output(quick_run):
    code, out, _ = quick_run
    assert code == 0
    for name in ("fig4_two_level.png", "fig5_three_level.png", "stability_map.png", "yaw_maneuver.png", "planning.png"):
        assert (out / name).stat().st_size > 10_000, name
    report = (out / "report.md").read_text()
    for section in (
        "Model and feedback linearization",
        "Printed formulas that do not match the model",
        "Simulation functions",
        "Figs. 4 and 5",
        "largest λ each architecture affords",
        "largest measurement noise",
        "stability map",
        "yaw maneuver",
        "plan that honours",
    ):
        assert section in report, section
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 5


def test_summary_json_has_every_field_and_the_theory_holds(quick_run):
    _, out, _ = quick_run
    s = json.loads((out / "summary.json").read_text())
    for key in (
        "linearization",
        "simulation_functions",
        "fig4_two_level",
        "fig5_three_level",
        "headline",
        "lambda_affordability",
        "noise_tolerance",
        "stability_map",
        "yaw_maneuver",
        "planning",
        "settings",
        "seconds",
    ):
        assert key in s, key
    lin = s["linearization"]
    assert lin["relative_degrees"] == [4, 4, 4, 2] and lin["auto_prolongation_full_model"] == {"w1": 2}
    assert lin["max_abs_diff_xi_t0"] < 0.01 and lin["max_abs_diff_xi_tf"] < 0.01
    assert all(d["certificate"] for d in s["simulation_functions"])
    # zero yaw: the small-yaw design is exact, so the two-level bound must hold (Fig. 4)
    assert s["fig4_two_level"]["status"] == "ok" and s["fig4_two_level"]["bound_held"] is True
    # three-level: bound (7) covers the flat reference
    assert s["fig5_three_level"]["bound_held"] is True
    # the exact dynamic linearization keeps the two-level guarantee during the yaw maneuver
    exact = s["yaw_maneuver"]["runs"]["two-level, exact design (full model)"]
    assert exact["status"] == "ok" and exact["bound_held"] is True
    for key, d in s["noise_tolerance"].items():
        assert d["noise_model"] and "largest_stable" in d, key


def test_readme_block_rendered_from_the_run(quick_run):
    _, out, readme = quick_run
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith("rest\n") and "old" not in text
    assert "fig4_two_level.png" in text and "two-level (Fig. 4)" in text
    assert (readme.parent / "docs" / "figures" / "fig4_two_level.png").exists()


def test_python_dash_m_and_bad_arguments():
    r = subprocess.run([sys.executable, "-m", "hierflat", "reproduce", "helicopter"], capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice" in r.stderr
    r = subprocess.run([sys.executable, "-m", "hierflat", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "reproduce" in r.stdout


def test_linearization_example_runs():
    from pathlib import Path

    ex = Path(__file__).resolve().parents[1] / "examples" / "linearize_your_model.py"
    r = subprocess.run([sys.executable, str(ex)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "prolongation={'v': 1}" in r.stdout and "symbolic=True" in r.stdout

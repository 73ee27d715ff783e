"""The example scripts run as a newcomer would run them: in a fresh process, from another folder."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def run_example(name: str, tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip


@pytest.mark.parametrize(
    "script, expected",
    [
        ("quadrotor_in_ten_lines.py", ["two-level run: ok at t = 20", "held: True"]),
        (
            "pvtol_from_scratch.py",
            ["prolongation {'u1': 2}, relative degrees (4, 4)", "two-level run: ok at t = 10", "bound (7) held: True"],
        ),
    ],
)
def test_example_runs_and_saves_its_figure(script, expected, tmp_path):
    png = tmp_path / "figure.png"
    r = run_example(script, tmp_path, str(png))
    assert r.returncode == 0, r.stderr
    for text in expected:
        assert text in r.stdout, r.stdout
    assert png.stat().st_size > 10_000
    assert f"figure: {png}" in r.stdout


def test_ten_lines_default_figure_path(tmp_path):
    r = run_example("quadrotor_in_ten_lines.py", tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "quadrotor_two_level.png").stat().st_size > 10_000


def test_pvtol_example_defines_its_model_itself():
    code = (EXAMPLES / "pvtol_from_scratch.py").read_text().split('"""', 2)[2]  # without the docstring
    assert "catalog" not in code and "hierflat.models" not in code
    assert "hf.ControlAffineSystem(" in code and 'prolong="auto"' in code


def test_reach_avoid_example_flies_both_plans_clear_of_the_obstacles(tmp_path):
    r = run_example("reach_avoid.py", tmp_path, str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert out.count("no obstacle touched") == 2 and "within the margin" in out, out
    assert "a constant tube 0.9 of the same certificate finds no plan" in out, out
    for name in ("reach_avoid_unicycle.png", "reach_avoid_quadrotor.png"):
        assert (tmp_path / "out" / name).stat().st_size > 10_000
    html = (tmp_path / "out" / "reach_avoid_quadrotor.html").read_text(encoding="utf-8")
    assert "plotly" in html and "certified tube" in html


@pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None, reason="no C compiler or make")
def test_export_c_example_builds_and_flies_the_c_controller(tmp_path):
    out = tmp_path / "out"
    r = run_example("export_c.py", tmp_path, str(out))
    assert "quad_output / quad_derivative equal the Python controller" in r.stdout
    assert r.stdout.count("bound (7) 1.967 held") == 2  # at 500 Hz and at 50 Hz
    assert (out / "software_in_the_loop.png").stat().st_size > 10_000
    assert subprocess.run(["make", "-C", str(out / "quad")], capture_output=True).returncode == 0

"""The main job: `hierflat reproduce quadrotor --quick` writes its outputs."""

import json
import subprocess
import sys

from hierflat.cli import main


def test_reproduce_quick_writes_report(tmp_path, capsys):
    out = tmp_path / "res"
    assert main(["reproduce", "quadrotor", "--quick", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["relative_degrees"] == [4, 4, 4, 2]
    assert summary["max_abs_diff_xi_t0"] < 0.01 and summary["max_abs_diff_xi_tf"] < 0.01
    assert summary["auto_prolongation_full_model"] == {"w1": 2}
    assert summary["symbolic_check_full_model"] is True
    report = (out / "report.md").read_text()
    assert "Printed formulas that do not match the model" in report
    assert (out / "report.html").stat().st_size > 1000
    err = capsys.readouterr().err
    assert "[1/4]" in err and "[4/4]" in err


def test_python_dash_m_and_bad_arguments(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hierflat", "reproduce", "helicopter"], capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice" in r.stderr
    r = subprocess.run([sys.executable, "-m", "hierflat", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "reproduce" in r.stdout


def test_examples_run():
    from pathlib import Path

    ex = Path(__file__).resolve().parents[1] / "examples" / "linearize_your_model.py"
    r = subprocess.run([sys.executable, str(ex)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "prolongation={'v': 1}" in r.stdout and "symbolic=True" in r.stdout

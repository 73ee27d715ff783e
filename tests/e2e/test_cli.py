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

    ex = Path(__file__).resolve().parents[2] / "examples" / "linearize_your_model.py"
    r = subprocess.run([sys.executable, str(ex)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "prolongation={'v': 1}" in r.stdout and "symbolic=True" in r.stdout


# --------------------------------------------------------------------------- no tracebacks (issue 9, item 7)
SMALL = """\
scenarios:
  hover:
    model: pvtol
    prolong: auto
    architecture: two-level
    decay: 1.0
    x0: [0, 0, 0, 0, 0, 0, 1, 0]
    t_span: [0, 1]
    plan: {kind: straight_line, z0: [0, 0], zf: [1, 1]}
"""

EVIL = """\
scenarios:
  pwn:
    model: "os:system"
    model_params: {{command: "touch {sentinel}"}}
    architecture: two-level
    decay: 1
    x0: [0]
    t_span: [0, 1]
    plan: {{kind: straight_line, z0: [0], zf: [1]}}
"""

# the "billion laughs": nine levels of nine aliases, 9**9 strings once expanded, from under 400 bytes
BOMB = (
    'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    + "".join(f"{c}: &{c} [{','.join([f'*{p}'] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi"))
    + "scenarios: *i\n"
)


def _assert_clean_error(code, err, *needles):
    assert code != 0
    assert "Traceback" not in err, err
    assert err.startswith("hierflat: error: ") and "\n  fix: " in err, err
    for n in needles:
        assert n in err, (n, err)


@pytest.mark.parametrize(
    ("content", "needles"),
    [
        pytest.param(bytes(range(256)) * 8, ["binary file"], id="binary"),
        pytest.param(b"[" * 50_000 + b"]" * 50_000, ["nested more than"], id="deep-nesting"),
        pytest.param(BOMB.encode(), ["anchors and aliases"], id="alias-bomb"),
        pytest.param(b"scenarios: {a: [1, 2}\n", ["not valid YAML"], id="yaml-syntax"),
        pytest.param("description: caf\u00e9\n".encode("latin-1"), ["not UTF-8"], id="latin-1"),
    ],
)
def test_bad_files_print_cause_and_fix(tmp_path, capsys, content, needles):
    f = tmp_path / "bad.yaml"
    f.write_bytes(content)
    code = main(["run", str(f), "--out", str(tmp_path / "out")])
    _assert_clean_error(code, capsys.readouterr().err, *needles)
    assert not (tmp_path / "out").exists()  # refused before anything was written


@pytest.mark.parametrize("opt_in", [[], ["--allow-import"]])
def test_malicious_scenario_is_refused_and_nothing_runs(tmp_path, capsys, opt_in):
    sentinel = tmp_path / "sentinel"
    f = tmp_path / "evil.yaml"
    f.write_text(EVIL.format(sentinel=sentinel))
    code = main(["run", str(f), "--out", str(tmp_path / "out"), *opt_in])
    err = capsys.readouterr().err
    _assert_clean_error(code, err, "scenarios.pwn.model")
    assert ("standard library" in err) if opt_in else ("--allow-import" in err and "register_model" in err)
    assert not sentinel.exists()


def test_unwritable_out_folder(tmp_path, capsys, monkeypatch):
    f = tmp_path / "s.yaml"
    f.write_text(SMALL)
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    code = main(["run", str(f), "--out", str(blocker / "out")])  # a file where a folder must go
    _assert_clean_error(code, capsys.readouterr().err, str(blocker))
    # a permission error, as a read-only folder gives (root ignores chmod, so it is raised here)
    from pathlib import Path

    def refuse(self, *a, **k):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", refuse)
    code = main(["run", str(f), "--out", str(tmp_path / "ro" / "out")])
    _assert_clean_error(code, capsys.readouterr().err, "permission denied", "--out")


@pytest.mark.skipif(not hasattr(__import__("os"), "geteuid") or __import__("os").geteuid() == 0, reason="root")
def test_read_only_out_folder(tmp_path, capsys):
    f = tmp_path / "s.yaml"
    f.write_text(SMALL)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        code = main(["run", str(f), "--out", str(ro / "out")])
    finally:
        ro.chmod(0o700)
    _assert_clean_error(code, capsys.readouterr().err, "permission denied")


def test_missing_file_and_folder(tmp_path, capsys):
    code = main(["run", str(tmp_path / "nope.yaml")])
    _assert_clean_error(code, capsys.readouterr().err, "no scenario file")
    code = main(["run", str(tmp_path)])
    _assert_clean_error(code, capsys.readouterr().err, "is a folder")


@pytest.mark.parametrize(
    ("exc", "code", "needles"),
    [
        (RuntimeError("kernel compilation failed"), 1, ["kernel compilation failed", "--debug"]),
        (UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"), 2, ["not UTF-8"]),
        (RecursionError("maximum recursion depth exceeded"), 2, ["nested too deeply"]),
        (OSError(28, "No space left on device", "out/x.json"), 1, ["no space left", "free disk space"]),
        (ImportError("No module named 'dask'", name="dask"), 1, ["pip install dask"]),
        (MemoryError(), 1, ["out of memory", "t_eval"]),
    ],
)
def test_environment_errors_print_cause_and_fix(tmp_path, capsys, monkeypatch, exc, code, needles):
    from hierflat.scenario import command_line

    def fail(*a, **k):
        raise exc

    monkeypatch.setattr(command_line, "run_file", fail)
    f = tmp_path / "s.yaml"
    f.write_text(SMALL)
    assert main(["run", str(f), "--out", str(tmp_path / "out")]) == code
    _assert_clean_error(code, capsys.readouterr().err, *needles)


def test_a_failing_scenario_is_reported_on_stderr(tmp_path, capsys):
    """A scenario that fails to build exits 1 and says so on stderr, not only in the report (even with --quiet)."""
    f = tmp_path / "s.yaml"
    f.write_text(SMALL.replace("prolong: auto", "prolong: {w1: 5}"))
    code = main(["run", str(f), "--out", str(tmp_path / "out"), "--quiet"])
    _assert_clean_error(code, capsys.readouterr().err, "1 of 1 scenario(s) failed", "report.md")
    assert code == 1


def test_yaml_error_from_a_sweep_grid_file(tmp_path, capsys):
    grid = tmp_path / "grid.yaml"
    grid.write_text("decay: [1, 2\n")
    code = main(
        ["sweep", "paper_quadrotor", "-s", "two_level", "--grid-file", str(grid), "-o", str(tmp_path / "s.csv")]
    )
    err = capsys.readouterr().err
    assert code != 0 and "Traceback" not in err and "error" in err and "YAML" in err, err


def test_interrupt_and_internal_errors(tmp_path, capsys, monkeypatch):
    from hierflat.scenario import command_line

    f = tmp_path / "s.yaml"
    f.write_text(SMALL)
    args = ["run", str(f), "--out", str(tmp_path / "out")]

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(command_line, "run_file", interrupt)
    assert main(args) == 130
    assert capsys.readouterr().err == "hierflat: interrupted\n"

    def bug(*a, **k):
        raise TypeError("unsupported operand type(s) for +: 'int' and 'str'")

    monkeypatch.setattr(command_line, "run_file", bug)
    monkeypatch.delenv("HIERFLAT_DEBUG", raising=False)
    assert main(args) == 3
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith("hierflat: internal error: TypeError: unsupported operand")
    assert "--debug" in err and "report" in err and "test_cli.py" in err  # where it was raised
    with pytest.raises(TypeError, match="unsupported operand"):  # --debug anywhere: the traceback is shown
        main([*args, "--debug"])
    monkeypatch.setenv("HIERFLAT_DEBUG", "1")
    with pytest.raises(TypeError):
        main(args)


def test_console_script_never_prints_a_traceback(tmp_path):
    """The real entry point, as a user runs it, on the malicious file and the alias bomb."""
    sentinel = tmp_path / "sentinel"
    (tmp_path / "evil.yaml").write_text(EVIL.format(sentinel=sentinel))
    (tmp_path / "bomb.yaml").write_text(BOMB)
    for name in ("evil.yaml", "bomb.yaml"):
        r = subprocess.run(
            [sys.executable, "-m", "hierflat", "run", name, "--out", "out"],
            capture_output=True, text=True, cwd=tmp_path, timeout=120,
        )  # fmt: skip
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.startswith("hierflat: error: ") and "fix:" in r.stderr
    assert not sentinel.exists() and not (tmp_path / "out").exists()

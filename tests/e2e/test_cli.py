"""The main job: `hierflat reproduce quadrotor --quick` writes its outputs, and they hold up."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from hierflat.cli import main
from hierflat.scenario import load_scenarios
from hierflat.studies.report import fmt


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    readme = out / "README.md"
    readme.write_text("intro\n<!-- headline:start -->\nTHE-OLD-BLOCK\n<!-- headline:end -->\nrest\n")
    code = main(["reproduce", "quadrotor", "--quick", "--out", str(out), "--readme", str(readme)])
    return code, out, readme


#: The figures of the study (each written as PNG, PDF and SVG).
FIGURES = ("fig4_two_level", "fig4_two_level_error", "fig4_two_level_eq6", "fig4_two_level_eq6_error",
           "fig5_three_level", "fig5_three_level_error", "fig5_three_level_eq6", "fig5_three_level_eq6_error",
           "lambda_sweep", "noise_sweep", "stability_map", "yaw_maneuver", "planning", "reach_avoid")  # fmt: skip


def test_reproduce_quick_writes_every_output(quick_run):
    code, out, _ = quick_run
    assert code == 0
    for name in FIGURES:
        assert (out / f"{name}.png").stat().st_size > 10_000, name
        assert (out / f"{name}.pdf").read_bytes().startswith(b"%PDF"), name
        assert "<svg" in (out / f"{name}.svg").read_text(encoding="utf-8"), name
    report = (out / "report.md").read_text()
    assert report.index("## Paper vs hierflat") < report.index("## Inputs of the study")
    for section in (
        "Paper vs hierflat",
        "Inputs of the study",
        "Model and feedback linearization",
        "Simulation functions",
        "Figs. 4 and 5",
        "largest λ each architecture affords",
        "largest measurement noise",
        "stability map",
        "the same λ gives the same bound",
        "more robust",
        "yaw maneuver",
        "plan that honours",
        "certified planning through a window and a forest",
        "Errata",
        "The tracking law u_2^F uses the x error",
        "How this was produced",
    ):
        assert section in report, section
    assert "../" not in report and "docs/" not in report  # the report stands alone
    assert "plotly" in (out / "reach_avoid.html").read_text(encoding="utf-8")
    obs = json.loads((out / "summary.json").read_text())["obstacles"]
    assert obs["certified_clearance"] >= 0 and not obs["flight"]["touched"] and obs["flight"]["within_margin"]
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == report.count("](") == len(FIGURES)


def test_the_study_figures_carry_the_bound_and_the_three_curves(quick_run):
    """The SVGs keep the gids of the curves: the bound (7) and its decaying form on every error figure, the
    actual flight and the plan on every flight figure, the reference on the three-level ones."""
    _, out, _ = quick_run
    for name in FIGURES[:8]:
        svg = (out / f"{name}.svg").read_text(encoding="utf-8")
        if name.endswith("_error"):
            for gid in ("bound7", "envelope", "V", "output_error"):
                assert f'id="{gid}"' in svg, (name, gid)
        else:
            for gid in ("actual", "plan"):
                assert f'id="{gid}"' in svg, (name, gid)
            assert ('id="reference"' in svg) == name.startswith("fig5"), name


def test_fig4_is_the_papers_design_and_its_final_error_is_the_ramp_lag(quick_run):
    """Fig. 4 is flown with the printed R = 119.868; its final error is the steady ramp lag of that design,
    computed here by hand from the scenario file (per chain at rest: e1 = v, e2 = e3 = 0, u = Rv + k1 e0 + k2 v = 0)."""
    _, out, _ = quick_run
    s = json.loads((out / "summary.json").read_text())
    sc = load_scenarios("paper_quadrotor")["two_level"]
    assert sc.R == 119.868
    fig4 = s["fig4_two_level"]
    assert fig4["R"] == 119.868 and fig4["R_rule"] == "given" and fig4["design"] == "paper"
    kb = np.asarray(sc.K["per_chain"], dtype=float) * sc.K["scale"]
    duration = sc.t_span[1] - sc.t_span[0]
    v = (np.asarray(sc.plan["zf"], dtype=float) - np.asarray(sc.plan["z0"], dtype=float)) / duration
    lag = abs(sc.R + kb[1]) / abs(kb[0]) * np.linalg.norm(v)
    assert fig4["final_output_error"] == pytest.approx(lag, rel=1e-6)
    assert fig4["status"] == "ok" and fig4["bound_held"] and fig4["error_below_envelope"]
    # hierflat's eq. (6) design beside it: a different R and a different lag, by the same formula
    eq6 = s["fig4_two_level_eq6"]
    assert eq6["R"] != fig4["R"] and eq6["final_output_error"] == pytest.approx(
        abs(eq6["R"] + kb[1]) / abs(kb[0]) * np.linalg.norm(v), rel=1e-6
    )
    # Fig. 5: the printed R = 2880; the three-level bound covers the reference only, and says so
    assert s["fig5_three_level"]["R"] == 2880.0
    assert "reference only" in s["headline"][2][4]


def test_every_number_of_the_paper_vs_hierflat_table_is_a_computed_field(quick_run):
    _, out, _ = quick_run
    s = json.loads((out / "summary.json").read_text())
    report = (out / "report.md").read_text()
    rows = s["paper_vs_hierflat"]
    assert len(rows) >= 20
    for row in rows:
        values = []
        for path in row["fields"]:
            v = s
            for k in path:
                v = v[k]
            # a computed value (a number, a flag, a list of numbers, or null for a missing one), not text
            assert v is None or isinstance(v, (int, float, bool, list)), (
                row["quantity"],
                path,
                v,
            )  # computed, not text
            values.append(fmt(v, row["digits"]))
        assert row["hierflat"] == " vs ".join(values), row
        cells = [row["quantity"], row["paper"], row["hierflat"], row["difference"], row["verdict"]]
        assert "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |" in report, row["quantity"]
        assert row["verdict"], row


def test_summary_json_has_every_field_and_the_theory_holds(quick_run):
    _, out, _ = quick_run
    s = json.loads((out / "summary.json").read_text())
    for key in (
        "provenance",
        "inputs",
        "linearization",
        "simulation_functions",
        "fig4_two_level",
        "fig5_three_level",
        "fig5_transient",
        "headline",
        "lambda_affordability",
        "noise_tolerance",
        "noise_certified",
        "stability_map",
        "same_lambda",
        "robustness",
        "yaw_maneuver",
        "planning",
        "errata",
        "paper_vs_hierflat",
        "settings",
        "seconds",
    ):
        assert key in s, key
    prov = s["provenance"]
    for key in ("command", "hierflat", "commit", "date_utc", "python", "libraries", "solver", "quick"):
        assert key in prov, key
    assert prov["quick"] is True and prov["solver"]["rtol"] == 1e-8 and prov["libraries"]["numpy"] == np.__version__
    lin = s["linearization"]
    assert lin["relative_degrees"] == [4, 4, 4, 2] and lin["auto_prolongation_full_model"] == {"w1": 2}
    assert lin["max_abs_diff_xi_t0"] < 0.01 and lin["max_abs_diff_xi_tf"] < 0.01
    designs = s["simulation_functions"]["designs"]
    assert all(d["certificate"] for d in designs.values())
    assert all(d["certificate"] for d in s["simulation_functions"]["synthesized"].values())
    # the printed R lies in the range eq. (6) gives over the valid M
    for key in ("paper/3", "paper/10"):
        lo, hi = designs[key]["R_range_eq6"]
        assert lo < designs[key]["R_paper"] < hi
    # one definition of the bound: a design's bound (7) is the bound its run reports
    assert designs["paper/3"]["bound"] == pytest.approx(s["fig4_two_level"]["bound"], rel=1e-12)
    assert designs["paper/10"]["bound"] == pytest.approx(s["fig5_three_level"]["bound"], rel=1e-12)
    # zero yaw: the small-yaw design is exact, so the two-level bound must hold (Fig. 4)
    assert s["fig4_two_level"]["status"] == "ok" and s["fig4_two_level"]["bound_held"] is True
    assert s["fig5_three_level"]["bound_held"] is True
    # the three-level transient is what the linear tracking dynamics predict
    tr = s["fig5_transient"]
    assert tr["predicted_max_tracking_error"] == pytest.approx(tr["simulated_max_tracking_error"], rel=1e-3)
    # the exact dynamic linearization keeps the two-level guarantee during the yaw maneuver
    exact = s["yaw_maneuver"]["runs"]["two-level, exact design (full model)"]
    assert exact["status"] == "ok" and exact["bound_held"] is True
    for key, d in s["noise_tolerance"].items():
        assert d["noise_model"] and "largest_stable" in d, key
    er = s["errata"]
    assert er["printed_digits"]["truncated_only"] == ["ξ(t0) y''"] and not er["printed_digits"]["neither"]
    assert er["tracking_law"]["intended_stable"] and not er["tracking_law"]["printed_stable"]
    assert all(t["falling"] for t in er["thrust_below_gravity"])


def test_readme_block_rendered_from_the_run(quick_run):
    _, out, readme = quick_run
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith("rest\n") and "THE-OLD-BLOCK" not in text
    assert "fig4_two_level.png" in text and "two-level (Fig. 4)" in text
    assert "the paper's design" in text and "R = 119.868" in text  # the README names the design it shows
    for name in ("fig4_two_level.png", "fig4_two_level_error.png"):
        assert (readme.parent / "docs" / "figures" / name).exists()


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


@pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None, reason="no C compiler or make")
def test_export_c_then_make(tmp_path, capsys):
    """``hierflat export c paper_quadrotor --scenario two_level --out DIR && make -C DIR``, as the README says."""
    out = tmp_path / "quad"
    code = main(["export", "c", "paper_quadrotor", "--scenario", "two_level", "--out", str(out), "--name", "quad"])
    printed = capsys.readouterr().out
    assert code == 0
    assert "quad_output / quad_derivative equal the Python controller at 64 random states" in printed
    assert f"make -C {out}" in printed
    r = subprocess.run(["make", "-C", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (out / "libquad.a").exists() and (out / "libquad.so").exists()
    assert "quad_step(t, dt, x, c, w)" in (out / "README.md").read_text()
    # bad input: a name that is not a C identifier, an unknown scenario
    assert main(["export", "c", "paper_quadrotor", "--scenario", "two_level", "--out", str(out), "--name", "2x"]) == 2
    err = capsys.readouterr().err
    assert "C identifier" in err and "fix:" in err and "Traceback" not in err
    assert main(["export", "c", "paper_quadrotor", "--scenario", "nope", "--out", str(out)]) == 2
    assert "has no scenario 'nope'" in capsys.readouterr().err
    # the default name holds the file's and the scenario's (two exports in one firmware must differ)
    assert (
        main(["export", "c", "unicycle", "--scenario", "three_level", "--out", str(tmp_path / "u"), "--no-check"]) == 0
    )
    assert (tmp_path / "u" / "unicycle_three_level.h").exists()

"""The study's paper figures, checked from the figure objects: units, the bound (7) curve, one legend, files."""

import dataclasses
import re
import subprocess
import sys

import numpy as np
import pytest

from hierflat.scenario import load_scenarios
from hierflat.studies.figures import (
    DISPLAY_QUADROTOR,
    LOG_FLOOR,
    UNITS_QUADROTOR,
    axis_report,
    error_bound_figure,
    flight_figure,
    save_figure,
)

UNIT_AT_END = r"\([^()]*(\([^()]*\))?[^()]*\)$"  # "x (m)", "pitch input w2 (rad/(m·s²))"


@pytest.fixture(scope="module")
def runs():
    s = load_scenarios("paper_quadrotor")
    r2 = s["two_level"].build().run()
    r3 = s["three_level"].build().run()
    assert r2.ok and r3.ok and r2.reference_error is None and r3.reference_error is not None
    return r2, r3


@pytest.fixture(scope="module")
def extras(runs):
    """An envelope and a V on each run's t (V is 0 at first, to exercise the log axis's clip)."""
    out = []
    for r in runs:
        t = r.t
        env = np.exp(-3.0 * t) * r.bound_initial + (1 - np.exp(-3.0 * t)) * r.bound_gamma
        V = np.where(t < 0.5, 0.0, 0.5 * env)
        out.append((env, V))
    return out


@pytest.fixture(scope="module")
def flights(runs):
    return [flight_figure(r, title=f"{r.architecture} hierarchy") for r in runs]


@pytest.fixture(scope="module")
def errors(runs, extras):
    return [
        error_bound_figure(r, bound=r.bound, envelope=env, V=V, title=f"{r.architecture}: error against (7)")
        for r, (env, V) in zip(runs, extras)
    ]


def lines_by_gid(ax):
    return {ln.get_gid(): ln for ln in ax.get_lines()}


def lowest_in_column(fig):
    """The axes with no axes below them in any column they span."""
    axes = [a for a in fig.get_axes() if a.get_visible()]
    spans = {a: a.get_subplotspec() for a in axes}
    low = []
    for a in axes:
        sa = spans[a]
        below = any(
            spans[b].rowspan.start >= sa.rowspan.stop and set(spans[b].colspan) & set(sa.colspan)
            for b in axes
            if b is not a
        )
        if not below:
            low.append(a)
    return low


def test_every_axis_has_a_unit_and_the_time_axis_is_labelled(flights, errors):
    for fig in [*flights, *errors]:
        report = axis_report(fig)
        assert report
        for entry in report:
            assert re.search(UNIT_AT_END, entry["ylabel"]), entry["ylabel"]
        for ax in lowest_in_column(fig):
            assert ax.get_xlabel() == "t (s)"
    for entry in axis_report(errors[0]):
        assert entry["ylabel"] == "error (m)"


def test_flight_panels_show_the_run_with_the_units_of_the_quadrotor(runs, flights):
    for r, fig in zip(runs, flights):
        axes = fig.get_axes()
        wanted = ["x", "y", "z", "theta", "psi", "w1", "w2", "w3"]
        assert len(axes) == len(wanted)  # (no panel for the yaw that stays 0)
        for ax, nm in zip(axes, wanted):
            assert ax.get_ylabel() == f"{DISPLAY_QUADROTOR.get(nm, nm)} ({UNITS_QUADROTOR[nm]})"
            actual = lines_by_gid(ax)["actual"]
            if nm in r.input_names:
                expect = r.w[:, r.input_names.index(nm)]
            else:
                expect = r.state(nm)
            np.testing.assert_array_equal(actual.get_ydata(), expect)
            np.testing.assert_array_equal(actual.get_xdata(), r.t)
        for k, ax in enumerate(axes[:3]):
            got = lines_by_gid(ax)
            np.testing.assert_array_equal(got["plan"].get_ydata(), r.eta[:, k])
            if r.y_d is None:
                assert "reference" not in got
            else:
                ref, act = got["reference"], got["actual"]
                np.testing.assert_array_equal(ref.get_ydata(), r.y_d[:, k])
                assert ref.get_color() != act.get_color() and ref.get_linestyle() != act.get_linestyle()
                # drawn under the actual trajectory, but wider and marked so that it stays visible
                assert ref.get_zorder() < act.get_zorder()
                assert ref.get_linewidth() > act.get_linewidth() and ref.get_marker() not in (None, "None", "")


def test_one_legend_per_figure(flights, errors):
    for fig in [*flights, *errors]:
        assert len(fig.legends) == 1
        assert all(ax.get_legend() is None for ax in fig.get_axes())
        assert not any(e["legend"] for e in axis_report(fig))
    two, three = ([t.get_text() for t in f.legends[0].get_texts()] for f in flights)
    assert two == ["actual", "plan η"]
    assert three == ["actual", "plan η", "reference y_d"]


def test_zero_yaw_is_noted_not_drawn(runs, flights):
    note = f"{DISPLAY_QUADROTOR['phi']} = 0 throughout"
    for r, fig in zip(runs, flights):
        assert np.max(np.abs(r.state("phi"))) == 0
        assert note in fig.get_suptitle()
    assert note not in flight_figure(runs[0], title="t", zero_note=False).get_suptitle()
    # a run whose yaw moves gets no note
    x = np.array(runs[0].x)
    x[5, runs[0].state_names.index("phi")] = 1e-9
    moved = dataclasses.replace(runs[0], x=x)
    assert note not in flight_figure(moved, title="t").get_suptitle()


def test_error_figure_draws_the_bound_the_envelope_and_V(runs, extras, errors):
    for r, (env, V), fig in zip(runs, extras, errors):
        ax_log, ax_lin = fig.get_axes()
        assert ax_log.get_yscale() == "log" and ax_lin.get_yscale() == "linear"
        log, lin = lines_by_gid(ax_log), lines_by_gid(ax_lin)
        np.testing.assert_array_equal(log["bound7"].get_ydata(), [r.bound, r.bound])
        np.testing.assert_array_equal(lin["bound7_zoom"].get_ydata(), [r.bound, r.bound])
        assert log["bound7"].get_label().startswith("bound (7)")
        assert log["envelope"].get_label() == "envelope e^(−λt)V0 + (1 − e^(−λt))γ"
        assert log["V"].get_label() == "V(z(t), ξ(t))"
        np.testing.assert_array_equal(log["envelope"].get_ydata(), np.maximum(env, LOG_FLOOR))
        np.testing.assert_array_equal(log["V"].get_ydata(), np.maximum(V, LOG_FLOOR))
        assert np.min(log["V"].get_ydata()) == LOG_FLOOR  # the zeros, clipped on the log axis only
        zoom = r.t <= r.t[0] + 3.0
        np.testing.assert_array_equal(lin["V_zoom"].get_ydata(), V[zoom])
        np.testing.assert_array_equal(lin["envelope_zoom"].get_ydata(), env[zoom])
        np.testing.assert_array_equal(lin["V_zoom"].get_xdata(), r.t[zoom])
        assert np.min(lin["V_zoom"].get_ydata()) == 0.0
        assert ax_lin.get_xlim() == (r.t[0], r.t[0] + 3.0)
        np.testing.assert_array_equal(lin["output_error_zoom"].get_ydata(), r.output_error[zoom])
    # without envelope and V: neither is drawn
    bare = error_bound_figure(runs[0], bound=runs[0].bound, title="t")
    gids = {ln["gid"] for e in axis_report(bare) for ln in e["lines"]}
    assert gids == {"output_error", "bound7", "output_error_zoom", "bound7_zoom"}


def test_three_level_errors_say_which_one_the_bound_covers(runs, errors):
    r2, r3 = runs
    labels2 = {ln.get_gid(): ln.get_label() for ln in errors[0].get_axes()[0].get_lines()}
    labels3 = {ln.get_gid(): ln.get_label() for ln in errors[1].get_axes()[0].get_lines()}
    assert labels2["output_error"] == "‖y − η‖" and "reference_error" not in labels2
    assert labels3["reference_error"] == "‖y_d − η‖"
    assert labels3["output_error"] == "‖y − η‖ (not covered by (7))"
    assert labels3["tracking_error"] == "‖y − y_d‖"
    log = lines_by_gid(errors[1].get_axes()[0])
    np.testing.assert_array_equal(log["reference_error"].get_ydata(), np.maximum(r3.reference_error, LOG_FLOOR))
    np.testing.assert_array_equal(log["tracking_error"].get_ydata(), np.maximum(r3.tracking_error, LOG_FLOOR))


def test_no_bound_draws_no_bound_line_and_says_so(runs):
    fig = error_bound_figure(runs[0], bound=float("nan"), title="own controller")
    gids = {ln["gid"] for e in axis_report(fig) for ln in e["lines"]}
    assert not {"bound7", "bound7_zoom"} & gids
    assert "no bound" in fig.get_suptitle()
    assert "no bound" not in error_bound_figure(runs[0], bound=runs[0].bound, title="t").get_suptitle()


def test_wrong_lengths_and_bad_arguments_are_refused(runs):
    r = runs[0]
    n = len(r.t)
    with pytest.raises(ValueError, match=rf"envelope .*expected length {n}"):
        error_bound_figure(r, bound=r.bound, envelope=np.zeros(n - 1), title="t")
    with pytest.raises(ValueError, match=rf"V .*expected length {n}"):
        error_bound_figure(r, bound=r.bound, V=np.zeros((n, 2)), title="t")
    with pytest.raises(ValueError, match="zoom"):
        error_bound_figure(r, bound=r.bound, zoom=0.0, title="t")
    with pytest.raises(ValueError, match="bound must be >= 0"):
        error_bound_figure(r, bound=-1.0, title="t")
    with pytest.raises(ValueError, match="no unit for 'w4'"):
        flight_figure(r, title="t", inputs=("w1", "w4"), units={k: u for k, u in UNITS_QUADROTOR.items() if k != "w4"})
    with pytest.raises(KeyError, match="no input 'w9'"):
        flight_figure(r, title="t", inputs=("w1", "w9"))


def test_save_figure_writes_png_pdf_svg(runs, tmp_path):
    from matplotlib.image import imread

    fig = flight_figure(runs[1], title="three-level")
    w_in, h_in = fig.get_size_inches()
    names = save_figure(fig, tmp_path / "figs", "fig5")
    assert names == ("fig5.png", "fig5.pdf", "fig5.svg")
    out = tmp_path / "figs"
    assert sorted(p.name for p in out.iterdir()) == sorted(names)
    png = imread(out / "fig5.png")
    assert png.shape[:2] == (round(h_in * 200), round(w_in * 200))
    assert (out / "fig5.pdf").read_bytes().startswith(b"%PDF")
    assert "<svg" in (out / "fig5.svg").read_text(encoding="utf-8")
    # the order asked for; a PNG at another dpi has the size that dpi gives
    assert save_figure(fig, out, "again", formats=("svg", "png"), dpi=50) == ("again.svg", "again.png")
    assert imread(out / "again.png").shape[:2] == (round(h_in * 50), round(w_in * 50))


def test_save_figure_refuses_unknown_formats_before_writing(runs, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(2, 1))
    with pytest.raises(ValueError, match=r"unknown format 'jpg'; allowed formats: \['png', 'pdf', 'svg'\]"):
        save_figure(fig, tmp_path, "f", formats=("png", "jpg"))
    with pytest.raises(ValueError, match="plain file name"):
        save_figure(fig, tmp_path, "sub/f")
    assert list(tmp_path.iterdir()) == []
    assert plt.fignum_exists(fig.number)
    save_figure(fig, tmp_path, "f", formats=("png",))
    assert not plt.fignum_exists(fig.number)  # a pyplot figure is closed once written


def test_importing_the_module_does_not_import_pyplot():
    code = "import sys, hierflat.studies.figures; print('matplotlib.pyplot' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"

"""plot_sweep's options for maps of one's own: a stricter outcome than the status, values in the cells, a map
into given axes, a shared colour scale and axis labels."""

from __future__ import annotations

import csv

import matplotlib.pyplot as plt
import numpy as np
import pytest

from hierflat.sweeps import plot_sweep

HEADER = ["run_key", "scenario", "decay", "noise_magnitude", "status", "error_type", "message", "architecture",
          "final_error", "max_error", "bound", "bound_held", "max_tracking_error", "final_tracking_error", "t_stop",
          "peak_w", "peak_abs_theta", "rhs_evaluations", "wall_time"]  # fmt: skip
#: (decay, noise magnitude, status, max error, peak |theta|): a 2 x 2 map; one run tilts beyond 1 rad but is ok.
RUNS = [
    (1.0, 0.0, "ok", 0.5, 0.1),
    (1.0, 0.2, "ok", 2.0, 0.2),
    (3.0, 0.0, "ok", 0.25, 1.5),
    (3.0, 0.2, "diverged", 40.0, 9.0),
]


@pytest.fixture
def sweep_file(tmp_path):
    path = tmp_path / "s.csv"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(HEADER)
        for k, (lam, a, status, err, tilt) in enumerate(RUNS):
            w.writerow([f"{k:016x}", "s", lam, a, status, "", "", "two-level", err / 2, err, 10.0,
                        status == "ok", "", "", 20.0, 1.0, tilt, 100, 0.1])  # fmt: skip
    return path


def tilted(row) -> str:
    """A criterion stricter than the status: a run that tilts beyond 1 rad is not counted."""
    return "attitude" if row["status"] == "ok" and row["peak_abs_theta"] > 1.0 else row["status"]


def legend_texts(ax) -> list[str]:
    leg = ax.get_legend()
    return [] if leg is None else [t.get_text() for t in leg.get_texts()]


def test_the_default_map_colours_every_run_that_finished(sweep_file):
    fig = plot_sweep(sweep_file)
    ax = fig.axes[0]
    cells = ax.images[0].get_array()
    # rows: decay 1, 3; columns: noise 0, 0.2 (x = decay by default: transposed here)
    assert cells[0, 1] == 0.25 and np.ma.is_masked(cells[1, 1]) and legend_texts(ax) == ["diverged"]
    assert not ax.texts
    plt.close(fig)


def test_an_outcome_marks_runs_that_finished_but_do_not_count(sweep_file):
    fig, axes = plt.subplots(1, 2)
    ret = plot_sweep(sweep_file, x="noise_magnitude", y="decay", ax=axes[0], outcome=tilted, annotate=True,
                     vmin=0.1, vmax=10.0, labels={"decay": "λ", "noise_magnitude": "bias a", "max_error": "max e"},
                     title="two-level")  # fmt: skip
    assert ret is fig
    ax = axes[0]
    cells = ax.images[0].get_array()  # rows: decay 1, 3; columns: noise 0, 0.2
    assert cells[0, 0] == 0.5 and cells[0, 1] == 2.0
    assert np.ma.is_masked(cells[1, 0]) and np.ma.is_masked(cells[1, 1])  # tilted, diverged
    assert legend_texts(ax) == ["attitude", "diverged"]
    assert sorted(t.get_text() for t in ax.texts) == ["0.5", "2"]  # the coloured cells only
    norm = ax.images[0].norm
    assert (norm.vmin, norm.vmax) == (0.1, 10.0)
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_title()) == ("bias a", "λ", "two-level")
    assert fig.axes[-1].get_ylabel() == "max e"  # the colour bar
    assert not axes[1].images and not axes[1].patches  # nothing drawn beside: no error distribution
    plt.close(fig)


def test_the_colour_limits_are_checked(sweep_file):
    with pytest.raises(ValueError, match="vmin must be a positive number"):
        plot_sweep(sweep_file, vmin=0.0)
    with pytest.raises(ValueError, match=r"vmin \(5\) must not exceed vmax \(1\)"):
        plot_sweep(sweep_file, vmin=5.0, vmax=1.0)


def test_marks_give_a_failure_the_same_marker_in_maps_side_by_side(sweep_file):
    """Without marks the first label seen gets the first marker; with marks the order is fixed."""

    def only_tilt(row) -> str:
        return "attitude" if row["peak_abs_theta"] > 1.0 and row["status"] == "ok" else "ok"

    def styles(ax) -> dict:
        leg = ax.get_legend()
        return {t.get_text(): h.get_paths()[0].vertices.tobytes() for t, h in zip(leg.get_texts(), leg.legend_handles)}

    fig, axes = plt.subplots(1, 3)
    plot_sweep(sweep_file, x="noise_magnitude", y="decay", ax=axes[0], outcome=tilted)  # attitude, diverged
    plot_sweep(sweep_file, x="noise_magnitude", y="decay", ax=axes[1], outcome=only_tilt)  # attitude only
    plot_sweep(sweep_file, x="noise_magnitude", y="decay", ax=axes[2], outcome=only_tilt, marks=["thrust", "attitude"])
    a, b, c = (styles(ax) for ax in axes)
    assert a["attitude"] == b["attitude"]  # both first among the labels beyond the built-in ones
    assert c["attitude"] != b["attitude"]  # second in the given order: another marker
    plt.close(fig)


def test_the_colour_scale_is_linear_below_a_decade_and_log_from_one(sweep_file):
    from matplotlib.colors import LogNorm

    fig = plot_sweep(sweep_file)  # the runs that finished span 0.25 to 2 m: less than a decade
    norm = fig.axes[0].images[0].norm
    assert not isinstance(norm, LogNorm) and (norm.vmin, norm.vmax) == (0.25, 2.0)
    plt.close(fig)
    fig = plot_sweep(sweep_file, vmin=0.1, vmax=10.0)
    assert isinstance(fig.axes[0].images[0].norm, LogNorm)
    plt.close(fig)

"""Figures of the quadrotor study fit for a paper: the flight (Figs. 4, 5) and the error against bound (7).

Every function returns a :class:`matplotlib.figure.Figure` made without
``pyplot`` (no global figure manager, no backend chosen), with units on every
axis and one legend for the whole figure; :func:`save_figure` writes it as PNG,
PDF and SVG.  :func:`axis_report` describes a figure's axes (labels, the gids
and labels of the lines) so that tests and reports can check a figure from the
object rather than from its pixels.

Examples
--------
>>> from hierflat.scenario import load_scenarios  # doctest: +SKIP
>>> r = load_scenarios("paper_quadrotor")["two_level"].build().run()  # doctest: +SKIP
>>> fig = flight_figure(r, title="Two-level hierarchy (λ = 3)")  # doctest: +SKIP
>>> save_figure(fig, "out", "fig4_two_level")  # doctest: +SKIP
('fig4_two_level.png', 'fig4_two_level.pdf', 'fig4_two_level.svg')
"""

from __future__ import annotations

import math
import sys
import types
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..models.quadrotor import UNITS as _QUADROTOR_UNITS

if TYPE_CHECKING:  # (matplotlib is imported inside the functions)
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ..sim.result import Result

__all__ = [
    "UNITS_QUADROTOR",
    "DISPLAY_QUADROTOR",
    "FORMATS",
    "save_figure",
    "flight_figure",
    "error_bound_figure",
    "axis_report",
]

#: Units of the quadrotor's states and inputs (read-only): the model's own
#: (:data:`hierflat.models.quadrotor.UNITS`), with the prolonged thrust's derivative ``w1_dot``.
UNITS_QUADROTOR: Mapping[str, str] = types.MappingProxyType({**_QUADROTOR_UNITS, "w1_dot": "m/s³"})

#: Display names of the quadrotor's angles and inputs (read-only); other names are shown as they are.
DISPLAY_QUADROTOR: Mapping[str, str] = types.MappingProxyType(
    {
        "phi": "φ (yaw)",
        "theta": "θ (pitch)",
        "psi": "ψ (roll)",
        "w1": "thrust w1",
        "w2": "pitch input w2",
        "w3": "roll input w3",
        "w4": "yaw input w4",
    }
)

#: The file formats :func:`save_figure` writes.
FORMATS: tuple[str, ...] = ("png", "pdf", "svg")

#: Smallest value drawn on a log axis (zeros are clipped to it there).
LOG_FLOOR = 1e-12

# Styles: the actual trajectory solid on top, the plan dashed black, the reference dotted
# (thicker, with markers every few samples, so that it stays visible under the actual one).
_ACTUAL = {"color": "tab:blue", "lw": 1.4, "ls": "-", "zorder": 3}
_PLAN = {"color": "black", "lw": 1.2, "ls": "--", "zorder": 2}
_REFERENCE = {"color": "tab:orange", "lw": 2.4, "ls": ":", "marker": "o", "ms": 3.0, "zorder": 2.5}
_MARKERS_PER_CURVE = 12

_FLIGHT_SIZE = (10.0, 7.5)
_ERROR_SIZE = (10.0, 4.2)


def _new_figure(figsize: tuple[float, float]) -> Figure:
    """A figure of no pyplot manager, with constrained layout."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


def _axis_label(name: str, units: Mapping[str, str], names: Mapping[str, str]) -> str:
    if name not in units:
        raise ValueError(
            f"no unit for {name!r}: every axis carries a unit; pass units= with an entry for {name!r} "
            f"(units known: {sorted(units)})"
        )
    return f"{names.get(name, name)} ({units[name]})"


def save_figure(
    fig: Figure,
    out_dir: str | Path,
    stem: str,
    *,
    dpi: float = 200,
    formats: Sequence[str] = FORMATS,
) -> tuple[str, ...]:
    """Write a figure as ``<stem>.<fmt>`` for each format, then close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (made by this module or by pyplot).
    out_dir : str or Path
        Folder to write into (created if missing).
    stem : str
        File name without extension; no folder part.
    dpi : float, default 200
        Resolution of the PNG: its pixel size is the figure size (in) × ``dpi``.
        The figure is saved at its own size (no tight bounding box).
    formats : sequence of str, default ("png", "pdf", "svg")
        Which of :data:`FORMATS` to write, in this order.

    Returns
    -------
    tuple of str
        The file names written (relative to ``out_dir``), in the order of ``formats``.

    Raises
    ------
    ValueError
        An unknown or repeated format, no format, a stem with a folder part, or a
        non-positive ``dpi``; nothing is written then.

    Notes
    -----
    PDF and SVG are written without a creation date, so that the same figure
    gives the same file.  A figure that pyplot manages is closed with
    ``pyplot.close``; one made without pyplot has nothing to close.
    """
    fmts = tuple(formats) if not isinstance(formats, str) else (formats,)
    if not fmts:
        raise ValueError(f"no format given; pass formats= with some of {list(FORMATS)}")
    for f in fmts:
        if f not in FORMATS:
            raise ValueError(f"unknown format {f!r}; allowed formats: {list(FORMATS)}")
    if len(set(fmts)) != len(fmts):
        raise ValueError(f"a format is repeated in {list(fmts)}; give each of {list(FORMATS)} once")
    if not stem or Path(stem).name != stem or stem in (".", ".."):
        raise ValueError(f"stem must be a plain file name without folder or extension, not {stem!r}")
    dpi = float(dpi)
    if not (math.isfinite(dpi) and dpi > 0):
        raise ValueError(f"dpi must be a positive number, not {dpi!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metadata = {"png": None, "pdf": {"CreationDate": None}, "svg": {"Date": None}}
    written = []
    for f in fmts:
        name = f"{stem}.{f}"
        fig.savefig(out / name, format=f, dpi=dpi, metadata=metadata[f])
        written.append(name)
    plt = sys.modules.get("matplotlib.pyplot")  # (only pyplot can manage a figure; none if never imported)
    if plt is not None:
        plt.close(fig)
    return tuple(written)


def _check_names(kind: str, requested: Sequence[str], available: Sequence[str]) -> tuple[str, ...]:
    req = (requested,) if isinstance(requested, str) else tuple(requested)
    for nm in req:
        if nm not in available:
            raise KeyError(f"no {kind} {nm!r} in the result; {kind}s: {list(available)}")
    return req


def _actual_output(result: Result, name: str) -> np.ndarray:
    if name in result.output_names:
        return result.y[:, result.output_names.index(name)]
    return result.state(name)


def _markevery(n: int) -> int:
    return max(1, n // _MARKERS_PER_CURVE)


def flight_figure(
    result: Result,
    *,
    title: str,
    outputs: Sequence[str] = ("x", "y", "z"),
    angles: Sequence[str] = ("theta", "psi"),
    inputs: Sequence[str] = ("w1", "w2", "w3"),
    units: Mapping[str, str] = UNITS_QUADROTOR,
    names: Mapping[str, str] = DISPLAY_QUADROTOR,
    zero_note: bool = True,
) -> Figure:
    """The flight of one run, in the style of the paper's Figs. 4 and 5.

    Three rows: the outputs (actual solid, plan η dashed black, flat reference
    y_d dotted with markers where the result has one); the angles and the first
    input (the thrust ``w1``); the remaining inputs.  Every y label carries a
    unit, the lowest panel of each column is labelled "t (s)", and one legend
    serves the whole figure.

    Parameters
    ----------
    result : hierflat.sim.result.Result
        A run (two- or three-level, or a controller of the user's own).
    title : str
        The figure's title.
    outputs : sequence of str, default ("x", "y", "z")
        Outputs to draw (names of ``result.output_names`` or states); an output
        among ``result.abstracted_outputs`` gets its plan η (and y_d).
    angles : sequence of str, default ("theta", "psi")
        States drawn in the second row; all of them are drawn.
    inputs : sequence of str, default ("w1", "w2", "w3")
        Inputs (``result.input_names``); the first joins the angles' row, the
        others make the third row.
    units : mapping, default :data:`UNITS_QUADROTOR`
        Unit of each name drawn (a name without a unit is refused).
    names : mapping, default :data:`DISPLAY_QUADROTOR`
        Display names (a name not in it is shown as it is).
    zero_note : bool, default True
        When the result has the yaw ``phi`` and it is 0 over the whole run, say
        so in the title ("φ (yaw) = 0 throughout"), so that no panel is spent on it.

    Returns
    -------
    matplotlib.figure.Figure
        Lines carry gids: ``"actual"``, ``"plan"``, ``"reference"``.

    Raises
    ------
    KeyError
        A name that the result does not have (the message lists those it has).
    ValueError
        A name with no unit in ``units``, or nothing to draw.
    """
    outs = _check_names("output", outputs, tuple(result.output_names) + tuple(result.state_names))
    angs = _check_names("state", angles, result.state_names)
    ins = _check_names("input", inputs, result.input_names)
    rows = [
        [("output", nm) for nm in outs],
        [("state", nm) for nm in angs] + [("input", nm) for nm in ins[:1]],
        [("input", nm) for nm in ins[1:]],
    ]
    rows = [r for r in rows if r]
    if not rows:
        raise ValueError("nothing to draw: give some outputs, angles or inputs")
    for r in rows:
        for _, nm in r:
            _axis_label(nm, units, names)  # (refuse a missing unit before drawing)
    ncol = max(len(r) for r in rows)
    fig = _new_figure(_FLIGHT_SIZE)
    grid = fig.add_gridspec(len(rows), ncol)
    t = np.asarray(result.t)
    has_plan = result.eta is not None
    has_ref = result.y_d is not None
    plan_label = "plan η" if math.isfinite(result.bound) else "reference (controller's own)"
    handles: dict[str, Any] = {}
    placed: dict[tuple[int, int], Axes] = {}
    first = None
    for i, row in enumerate(rows):
        for j, (kind, nm) in enumerate(row):
            ax = fig.add_subplot(grid[i, j], sharex=first)
            first = first or ax
            placed[(i, j)] = ax
            if kind == "output" and nm in result.abstracted_outputs:
                k = result.abstracted_outputs.index(nm)
                if has_plan:
                    (ln,) = ax.plot(t, result.eta[:, k], label=plan_label, gid="plan", **_PLAN)
                    handles.setdefault("plan", ln)
                if has_ref:
                    (ln,) = ax.plot(
                        t, result.y_d[:, k], label="reference y_d", gid="reference", markevery=_markevery(len(t)),
                        **_REFERENCE,
                    )  # fmt: skip
                    handles.setdefault("reference", ln)
            if kind == "output":
                y = _actual_output(result, nm)
            elif kind == "input":
                y = result.w[:, result.input_names.index(nm)]
            else:
                y = result.state(nm)
            (ln,) = ax.plot(t, y, label="actual", gid="actual", **_ACTUAL)
            handles.setdefault("actual", ln)
            ax.set_ylabel(_axis_label(nm, units, names))
            ax.grid(alpha=0.3, lw=0.5)
            ax.margins(x=0)
    for (i, j), ax in placed.items():
        if (i + 1, j) in placed:  # a panel below in this column: it shows the time axis
            ax.tick_params(labelbottom=False)
        else:
            ax.set_xlabel("t (s)")
    order = [k for k in ("actual", "plan", "reference") if k in handles]
    fig.legend(
        [handles[k] for k in order], [handles[k].get_label() for k in order],
        loc="outside lower center", ncols=len(order), frameon=False,
    )  # fmt: skip
    full_title = title
    if zero_note and "phi" in result.state_names and t.size:
        phi = result.state("phi")
        if np.all(phi == 0):
            full_title += f"\n{names.get('phi', 'phi')} = 0 throughout"
    fig.suptitle(full_title)
    return fig


def _on_time(name: str, a: Any, n: int) -> np.ndarray | None:
    if a is None:
        return None
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ValueError(
            f"{name} has shape {arr.shape}; expected length {n}, one value per entry of result.t "
            f"(evaluate {name} on result.t)"
        )
    return arr


def error_bound_figure(
    result: Result,
    *,
    bound: float,
    envelope: np.ndarray | None = None,
    V: np.ndarray | None = None,
    title: str,
    zoom: float = 3.0,
    units: str = "m",
) -> Figure:
    """The output error of one run against bound (7): whole run (log axis) and a zoom on the start.

    Left panel: the whole run on a log y axis (values clipped below at
    :data:`LOG_FLOOR` there); right panel: the first ``zoom`` seconds on a
    linear axis, with the data as they are (only the samples within the zoom).

    Parameters
    ----------
    result : hierflat.sim.result.Result
        A run.  Two-level (``result.reference_error is None``): ‖y − η‖ is drawn.
        Three-level: ‖y_d − η‖ (the quantity bound (7) covers there), ‖y − η‖
        (labelled as not covered by (7)) and ‖y − y_d‖.
    bound : float
        max{V(z0, ξ0), γ(‖v‖∞)}, drawn as a horizontal line (gid ``"bound7"``).
        NaN or ±inf means "no bound" (a controller that is not a hierarchy): no
        line is drawn and the title says so.
    envelope : array of shape (len(result.t),), optional
        The decaying bound e^{−λt}V0 + (1 − e^{−λt})γ on ``result.t`` (gid ``"envelope"``).
    V : array of shape (len(result.t),), optional
        The simulation function V(z(t), ξ(t)) along the run (gid ``"V"``).
    title : str
        The figure's title.
    zoom : float, default 3.0
        Length of the zoom from the start of the run (s).
    units : str, default "m"
        Unit of the errors (y label "error (<units>)").

    Returns
    -------
    matplotlib.figure.Figure
        Two axes; the zoom's lines carry the same gids with ``"_zoom"``
        appended (``"bound7_zoom"``, ...), so that the SVG's ids stay unique.
        Error curves have gids ``"output_error"``, ``"reference_error"``,
        ``"tracking_error"``.

    Raises
    ------
    ValueError
        ``envelope`` or ``V`` not of length ``len(result.t)`` (the message names
        which and the expected length), a negative bound, a zoom that is not a
        positive number, or a result with no output error.
    """
    t = np.asarray(result.t, dtype=float)
    n = t.shape[0]
    env = _on_time("envelope", envelope, n)
    Vt = _on_time("V", V, n)
    b = float(bound)
    has_bound = math.isfinite(b)
    if has_bound and b < 0:
        raise ValueError(f"bound must be >= 0 (it is max{{V(z0, ξ0), γ(‖v‖∞)}}), not {b!r}; NaN means no bound")
    z = float(zoom)
    if not (math.isfinite(z) and z > 0):
        raise ValueError(f"zoom must be a positive number of seconds, not {zoom!r}")
    if result.output_error is None:
        raise ValueError(
            "the result has no output error (its controller gives no reference η): there is nothing to "
            "compare with bound (7)"
        )
    curves: list[tuple[str, str, np.ndarray, dict]] = []
    if result.reference_error is None:
        curves.append(("output_error", "‖y − η‖", result.output_error, {"color": "tab:blue", "lw": 1.4}))
    else:
        curves.append(("reference_error", "‖y_d − η‖", result.reference_error, {"color": "tab:blue", "lw": 1.6}))
        curves.append(
            ("output_error", "‖y − η‖ (not covered by (7))", result.output_error, {"color": "tab:gray", "lw": 1.1})
        )
        if result.tracking_error is not None:
            curves.append(
                ("tracking_error", "‖y − y_d‖", result.tracking_error, {"color": "tab:purple", "lw": 1.1, "ls": "-."})
            )
    if Vt is not None:
        curves.append(("V", "V(z(t), ξ(t))", Vt, {"color": "tab:green", "lw": 1.2, "ls": (0, (5, 1, 1, 1))}))
    if env is not None:
        label = "envelope e^(−λt)V0 + (1 − e^(−λt))γ"
        curves.append(("envelope", label, env, {"color": "tab:red", "lw": 1.2, "ls": "--"}))

    fig = _new_figure(_ERROR_SIZE)
    ax_log, ax_lin = fig.subplots(1, 2)
    t0 = float(t[0]) if n else 0.0
    in_zoom = t <= t0 + z
    for gid, label, data, style in curves:
        data = np.asarray(data, dtype=float)
        ax_log.plot(t, np.maximum(data, LOG_FLOOR), label=label, gid=gid, **style)
        ax_lin.plot(t[in_zoom], data[in_zoom], label=label, gid=f"{gid}_zoom", **style)
    bound_style = {"color": "tab:red", "lw": 1.6, "ls": "-", "zorder": 1.5}
    if has_bound:
        label = f"bound (7) = {b:.3g} {units}"
        ax_log.axhline(max(b, LOG_FLOOR), label=label, gid="bound7", **bound_style)
        ax_lin.axhline(b, label=label, gid="bound7_zoom", **bound_style)
    ax_log.set_yscale("log")
    positive = [
        np.nanmin(np.where(np.asarray(d, dtype=float) > 0, d, np.nan))
        for _, _, d, _ in curves
        if np.any(np.asarray(d, dtype=float) > 0)
    ]
    if has_bound and b > 0:
        positive.append(b)
    if positive:  # (a zero clipped to LOG_FLOOR runs to the bottom edge rather than squashing the axis)
        ax_log.set_ylim(bottom=max(LOG_FLOOR, min(positive) / 3))
    ax_log.set_title("whole run (log scale)", fontsize="medium")
    ax_lin.set_title(f"first {z:g} s (linear scale)", fontsize="medium")
    if n:
        ax_log.set_xlim(t0, float(t[-1]))
        ax_lin.set_xlim(t0, t0 + z)
    ax_lin.set_ylim(bottom=0)
    for ax in (ax_log, ax_lin):
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"error ({units})")
        ax.grid(alpha=0.3, lw=0.5, which="major")
    handles = ax_log.get_lines()
    fig.legend(
        handles, [h.get_label() for h in handles], loc="outside lower center", ncols=min(len(handles), 3),
        frameon=False,
    )  # fmt: skip
    fig.suptitle(title if has_bound else f"{title} — no bound (7): the controller is not a hierarchy")
    return fig


def axis_report(fig: Figure) -> list[dict]:
    """What each visible axes of a figure shows: labels, scale and its lines.

    Parameters
    ----------
    fig : matplotlib.figure.Figure

    Returns
    -------
    list of dict
        One dict per visible axes, in the figure's order, with keys ``title``,
        ``xlabel``, ``ylabel``, ``yscale``, ``legend`` (True when the axes has
        a legend of its own) and ``lines``: a list of ``{"gid": ..., "label": ...}``
        (gid None where a line has none).
    """
    report = []
    for ax in fig.get_axes():
        if not ax.get_visible():
            continue
        report.append(
            {
                "title": ax.get_title(),
                "xlabel": ax.get_xlabel(),
                "ylabel": ax.get_ylabel(),
                "yscale": ax.get_yscale(),
                "legend": ax.get_legend() is not None,
                "lines": [{"gid": ln.get_gid(), "label": ln.get_label()} for ln in ax.get_lines()],
            }
        )
    return report

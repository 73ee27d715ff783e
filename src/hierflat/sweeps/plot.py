"""Plots of a sweep file: the stability map and the distribution of the error relative to bound (7)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .rows import _statuses
from .store import load_sweep

_FAIL_STYLE = {"diverged": ("x", "tab:red"), "singular": ("^", "tab:purple"), "error": ("s", "black")}
#: Markers of the other failure labels an ``outcome=`` gives, in the order they first appear.
_OTHER_STYLES = (("v", "tab:orange"), ("D", "tab:brown"), ("P", "tab:pink"), ("*", "tab:olive"), ("h", "tab:cyan"))


def _marker(label: str, seen: list[str]) -> tuple[str, str]:
    """The marker and colour of a failure label (``seen``: the labels in their order of appearance)."""
    if label in _FAIL_STYLE:
        return _FAIL_STYLE[label]
    others = [s for s in seen if s not in _FAIL_STYLE]
    k = others.index(label) if label in others else len(others)
    return _OTHER_STYLES[k] if k < len(_OTHER_STYLES) else ("o", "gray")


def plot_sweep(path, out_png=None, *, x: str = "decay", y: str = "noise_magnitude", color: str = "max_error",
               title: str | None = None, outcome: Callable[[Any], str] | None = None, annotate: bool = False,
               ax=None, vmin: float | None = None, vmax: float | None = None,
               labels: Mapping[str, str] | None = None, marks: Sequence[str] = ()):  # fmt: skip
    """Stability map and error distribution of a sweep file.

    Left: a map over ``x`` × ``y`` (default λ × noise magnitude); each cell's
    colour is the worst ``color`` (default the maximum output error) over the
    runs in it (seeds, ...), on a log scale (linear when the values span less
    than a decade); cells where a run failed are marked
    by the failure kind (diverged, singular, error).  Right: the distribution
    of the maximum error relative to bound (7) for the runs that finished
    (≤ 1: the bound held), with the count of each status.

    Parameters
    ----------
    path : path
        A sweep file (CSV).
    out_png : path, optional
        Where to save the figure.
    x, y : str
        Columns of the map; a missing or constant ``y`` gives a one-row map.
    color : str
        Numeric column coloured on the map.
    title : str, optional
        The figure's title; with ``ax``, the title of that map.
    outcome : callable, optional
        ``outcome(row)`` of each row (a ``pandas.Series`` of
        :func:`load_sweep`'s frame): ``"ok"`` for a run that counts, whose
        ``color`` colours its cell, else a label that marks the cell as
        failed (default: the row's ``status``).  Use it for a criterion
        stricter than the status, e.g. a run that finished but tilted beyond
        a limit (``lambda row: "attitude" if row["peak_abs_theta"] > 1 else
        row["status"]``).  Labels other than ``diverged``, ``singular`` and
        ``error`` get markers of their own, named in the legend.
    annotate : bool
        Write each coloured cell's value in it (3 significant digits).
    ax : matplotlib Axes, optional
        Draw only the map, into this Axes (the error distribution is left
        out): several maps in one figure.  ``out_png`` then saves that
        Axes' figure.
    vmin, vmax : float, optional
        Limits of the (log) colour scale; default the range of the coloured
        cells.  Give the same limits to maps that are to be compared.
    labels : mapping of column name to text, optional
        Axis labels of ``x`` and ``y`` and the colour bar's label of
        ``color`` (default: the column names; λ for ``decay``).
    marks : sequence of str
        Failure labels of ``outcome`` in the order their markers are given
        (labels not listed follow, in their order of appearance).  Give the
        same ``marks`` to maps drawn side by side so that a marker means the
        same failure in each.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        The file holds no runs, lacks a column, or ``vmin``/``vmax`` are not
        positive with ``vmin <= vmax``.

    Examples
    --------
    >>> fig = plot_sweep("sweep.csv", "sweep.png")            # doctest: +SKIP
    >>> fig, axes = plt.subplots(1, 2)                                            # doctest: +SKIP
    >>> for a, f in zip(axes, ["two.csv", "three.csv"]):                          # doctest: +SKIP
    ...     plot_sweep(f, x="noise_magnitude", y="decay", ax=a, annotate=True, vmin=1e-2, vmax=10)
    """
    import matplotlib

    if out_png is not None and matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo"):
        try:
            import matplotlib.pyplot as plt_

            plt_.switch_backend("Agg")
        except Exception:  # pragma: no cover
            pass
    import matplotlib.pyplot as plt

    df = load_sweep(path)
    if df.empty:
        raise ValueError(f"{path} holds no runs yet; run the sweep first")
    for col in (x, color):
        if col not in df.columns:
            raise ValueError(f"{path} has no column {col!r}; columns: {', '.join(df.columns)}")
    for name, v in (("vmin", vmin), ("vmax", vmax)):
        if v is not None and not (isinstance(v, (int, float, np.integer, np.floating)) and 0 < v < math.inf):
            raise ValueError(f"{name} must be a positive number (the colour scale is logarithmic), got {v!r}")
    if vmin is not None and vmax is not None and vmin > vmax:
        raise ValueError(f"vmin ({vmin:g}) must not exceed vmax ({vmax:g})")
    status = df["status"] if outcome is None else df.apply(lambda row: str(outcome(row)), axis=1)
    style = _Style(x, y, color, dict(labels or {}), annotate, vmin, vmax, tuple(str(m) for m in marks))
    if ax is not None:
        fig = ax.figure
        _draw_map(fig, ax, df, status, style)
        if title is not None:
            ax.set_title(title)
    else:
        fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.5))
        _draw_map(fig, ax0, df, status, style)
        _draw_distribution(ax1, df)
        fig.suptitle(title or f"sweep {Path(path).name}: {len(df)} runs")
        fig.tight_layout()
    if out_png is not None:
        fig.savefig(out_png, dpi=110)
    return fig


class _Style(NamedTuple):
    """How a map is drawn: its columns, labels, cell values and colour limits."""

    x: str
    y: str
    color: str
    labels: dict
    annotate: bool
    vmin: float | None
    vmax: float | None
    marks: tuple[str, ...] = ()


def _map_cells(df, status, x: str, ys, color: str, xv: list, yv: list):
    """The map's cells: the worst ``color`` of the runs that count (``status`` ok), and the worst failure of the
    others (error, then diverged, then singular, then any other label, the first seen)."""
    xi = {v: i for i, v in enumerate(xv)}
    yi = {v: i for i, v in enumerate(yv)}
    val = np.full((len(yv), len(xv)), np.nan)
    fail: dict[tuple[int, int], str] = {}
    for (_, row), yy, st in zip(df.iterrows(), ys, status):
        i, j = yi[yy], xi[row[x]]
        if st != "ok":
            prev = fail.get((i, j))
            order = {"error": 3, "diverged": 2, "singular": 1}
            if prev is None or order.get(st, 0) > order.get(prev, 0):
                fail[(i, j)] = st
            continue
        c = row[color]
        if c == c and (val[i, j] != val[i, j] or c > val[i, j]):
            val[i, j] = c
    return val, fail


def _draw_map(fig, ax0, df, status, style: _Style) -> None:
    """The stability map over ``x`` × ``y``: worst ``color`` on a log scale (linear when the values span less
    than a decade, where a log scale has no labelled ticks), failed cells marked by kind."""
    from matplotlib.colors import LogNorm, Normalize

    x, y, color, labels = style.x, style.y, style.color, style.labels
    has_y = y in df.columns and df[y].nunique(dropna=False) > 1
    xs = df[x]
    ys = df[y] if has_y else np.zeros(len(df))
    xv = sorted(set(xs.tolist()), key=_sort_key)
    yv = sorted(set(list(ys)), key=_sort_key)
    val, fail = _map_cells(df, status, x, ys, color, xv, yv)
    pos = val[np.isfinite(val) & (val > 0)]
    norm = None
    if pos.size or (style.vmin is not None and style.vmax is not None):
        lo = style.vmin if style.vmin is not None else float(pos.min())
        hi = style.vmax if style.vmax is not None else float(pos.max())
        hi = max(hi, lo * 1.0001)
        norm = LogNorm(vmin=lo, vmax=hi) if hi >= 10 * lo else Normalize(vmin=lo, vmax=hi)
    im = ax0.imshow(np.where(val > 0, val, np.nan), origin="lower", aspect="auto", cmap="viridis", norm=norm)
    if norm is not None:
        fig.colorbar(im, ax=ax0, label=labels.get(color, f"worst {color} (runs that finished)"))
    if style.annotate:
        for i, j in zip(*np.nonzero(np.isfinite(val))):
            bright = norm is not None and val[i, j] > 0 and float(norm(val[i, j])) > 0.6  # viridis turns yellow
            ax0.text(j, i, f"{val[i, j]:.3g}", ha="center", va="center", fontsize=7, color="k" if bright else "w")
    seen: list[str] = []  # the failure labels, in their order of appearance (one legend entry each)
    for (i, j), st in fail.items():
        first = st not in seen
        if first:
            seen.append(st)
        mk, col = _marker(st, [*style.marks, *(m for m in seen if m not in style.marks)])
        ax0.scatter([j], [i], marker=mk, color=col, s=80, label=st if first else None, zorder=3)
    if seen:
        ax0.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=len(seen), fontsize=8,
                   title="a run in the cell failed", title_fontsize=8, frameon=False)  # fmt: skip
    ax0.set_xticks(range(len(xv)))
    ax0.set_xticklabels([_label(v) for v in xv], rotation=45 if len(xv) > 8 else 0, fontsize=8)
    ax0.set_yticks(range(len(yv)))
    ax0.set_yticklabels([_label(v) for v in yv] if has_y else [""], fontsize=8)
    ax0.set_xlabel(labels.get(x, "λ" if x == "decay" else x))
    ax0.set_ylabel(labels.get(y, "λ" if y == "decay" else y) if has_y else "")
    ax0.set_title("stability map")


def _draw_distribution(ax1, df) -> None:
    """The distribution of max error / bound (7) of the runs that finished, with the count of each status."""
    okr = df[df["status"] == "ok"]
    ratio = (okr["max_error"] / okr["bound"]).to_numpy(dtype=float) if "bound" in okr else np.array([])
    ratio = ratio[np.isfinite(ratio)]
    counts = df["status"].value_counts().to_dict()
    label = ", ".join(f"{k}: {counts[k]}" for k in _statuses() if k in counts)
    if ratio.size:
        ax1.hist(ratio, bins=min(50, max(5, ratio.size // 5)), color="tab:blue", alpha=0.8)
        ax1.axvline(1.0, color="tab:red", ls="--", label="bound (7)")
        ax1.legend(fontsize=8)
    ax1.set_xlabel("max ‖y − η‖ / bound (7)")
    ax1.set_ylabel("runs")
    ax1.set_title(f"error distribution ({label})", fontsize=10)


def _sort_key(v):
    if isinstance(v, (int, float, np.integer, np.floating)) and not (isinstance(v, float) and math.isnan(v)):
        return (0, float(v), "")
    return (1, 0.0, str(v))


def _label(v) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{v:g}"
    return str(v)

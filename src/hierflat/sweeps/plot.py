"""Plots of a sweep file: the stability map and the distribution of the error relative to bound (7)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .rows import _statuses
from .store import load_sweep

_FAIL_STYLE = {"diverged": ("x", "tab:red"), "singular": ("^", "tab:purple"), "error": ("s", "black")}


def plot_sweep(path, out_png=None, *, x: str = "decay", y: str = "noise_magnitude", color: str = "max_error",
               title: str | None = None):  # fmt: skip
    """Stability map and error distribution of a sweep file.

    Left: a map over ``x`` × ``y`` (default λ × noise magnitude); each cell's
    colour is the worst ``color`` (default the maximum output error) over the
    runs in it (seeds, ...), log scale; cells where a run failed are marked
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

    Returns
    -------
    matplotlib.figure.Figure

    Examples
    --------
    >>> fig = plot_sweep("sweep.csv", "sweep.png")            # doctest: +SKIP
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
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.5))
    _draw_map(fig, ax0, df, x, y, color)
    _draw_distribution(ax1, df)
    fig.suptitle(title or f"sweep {Path(path).name}: {len(df)} runs")
    fig.tight_layout()
    if out_png is not None:
        fig.savefig(out_png, dpi=110)
    return fig


def _map_cells(df, x: str, ys, color: str, xv: list, yv: list):
    """The map's cells: the worst ``color`` of the runs that finished, and the worst failure of the others."""
    xi = {v: i for i, v in enumerate(xv)}
    yi = {v: i for i, v in enumerate(yv)}
    val = np.full((len(yv), len(xv)), np.nan)
    fail: dict[tuple[int, int], str] = {}
    for (_, row), yy in zip(df.iterrows(), ys):
        i, j = yi[yy], xi[row[x]]
        st = row["status"]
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


def _draw_map(fig, ax0, df, x: str, y: str, color: str) -> None:
    """The stability map over ``x`` × ``y``: worst ``color`` on a log scale, failed cells marked by kind."""
    from matplotlib.colors import LogNorm

    has_y = y in df.columns and df[y].nunique(dropna=False) > 1
    xs = df[x]
    ys = df[y] if has_y else np.zeros(len(df))
    xv = sorted(set(xs.tolist()), key=_sort_key)
    yv = sorted(set(list(ys)), key=_sort_key)
    val, fail = _map_cells(df, x, ys, color, xv, yv)
    pos = val[np.isfinite(val) & (val > 0)]
    norm = LogNorm(vmin=pos.min(), vmax=max(pos.max(), pos.min() * 1.0001)) if pos.size else None
    im = ax0.imshow(np.where(val > 0, val, np.nan), origin="lower", aspect="auto", cmap="viridis", norm=norm)
    if pos.size:
        fig.colorbar(im, ax=ax0, label=f"worst {color} (runs that finished)")
    seen = set()
    for (i, j), st in fail.items():
        mk, col = _FAIL_STYLE.get(st, ("o", "gray"))
        ax0.scatter([j], [i], marker=mk, color=col, s=80, label=st if st not in seen else None, zorder=3)
        seen.add(st)
    if seen:
        ax0.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=len(seen), fontsize=8,
                   title="a run in the cell failed", title_fontsize=8, frameon=False)  # fmt: skip
    ax0.set_xticks(range(len(xv)))
    ax0.set_xticklabels([_label(v) for v in xv], rotation=45 if len(xv) > 8 else 0, fontsize=8)
    ax0.set_yticks(range(len(yv)))
    ax0.set_yticklabels([_label(v) for v in yv] if has_y else [""], fontsize=8)
    ax0.set_xlabel("λ" if x == "decay" else x)
    ax0.set_ylabel(y if has_y else "")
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

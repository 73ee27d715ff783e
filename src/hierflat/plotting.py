"""Figures: the paper's style of trajectory plot (Figs. 4 and 5)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["plot_result", "GREEK"]

#: Display names for the quadrotor's angles, as the paper names them (Fig. 3); pass ``labels=GREEK`` for it.
GREEK = {"phi": "φ (yaw)", "theta": "θ (pitch)", "psi": "ψ (roll)"}
#: Greek letters for state names that spell one (any model: a car's heading ``theta`` is θ, not a pitch).
_LETTERS = {"phi": "φ", "theta": "θ", "psi": "ψ", "omega": "ω", "alpha": "α", "beta": "β", "gamma": "γ",
            "delta": "δ"}  # fmt: skip


def plot_result(result, states: Sequence[str] | None = None, *, labels=None, ax=None, title=None):
    """Plot chosen states against time, with the planned flat outputs dashed.

    One panel per state (two rows of three for six states).  A state that is
    an abstracted flat output gets its plan η(t) dashed; with a three-level
    run, the flat reference y_d is dotted.
    """
    import matplotlib.pyplot as plt

    names = list(states) if states is not None else list(result.state_names[:6])
    for nm in names:
        if nm not in result.state_names:
            raise KeyError(f"no state {nm!r}; states: {list(result.state_names)}")
    lab = {nm: _LETTERS.get(nm, nm) for nm in result.state_names}
    lab.update(labels or {})
    ncol = 3 if len(names) > 3 else len(names)
    nrow = int(np.ceil(len(names) / ncol))
    if ax is None:
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), sharex=True, squeeze=False)
        axes = axes.ravel()
    else:
        axes = np.atleast_1d(ax).ravel()
        fig = axes[0].figure
    for k, nm in enumerate(names):
        a = axes[k]
        a.plot(result.t, result.state(nm), lw=1.6, label=lab.get(nm, nm))
        if nm in result.abstracted_outputs and result.eta is not None:
            j = result.abstracted_outputs.index(nm)
            label = "plan η" if np.isfinite(result.bound) else "reference"
            a.plot(result.t, result.eta[:, j], "--", lw=1.2, color="k", label=label)
            if result.y_d is not None:
                a.plot(result.t, result.y_d[:, j], ":", lw=1.2, color="tab:red", label="reference y_d")
        unit = _unit_of(result, nm)
        a.set_ylabel(lab.get(nm, nm) + (f" ({unit})" if unit else ""))
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    for a in axes[len(names) :]:
        a.set_visible(False)
    for a in axes[max(0, len(names) - ncol) : len(names)]:
        a.set_xlabel("t (s)")
    if title is None:
        title = f"{result.architecture}: {result.status.value}"
        title += f", bound (7) = {result.bound:.3g}" if np.isfinite(result.bound) else " (no bound: not a hierarchy)"
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _unit_of(result, name: str) -> str | None:
    """The model's unit of a state, when the result carries its model's units."""
    units = getattr(result, "units", None) or {}
    return units.get(name)

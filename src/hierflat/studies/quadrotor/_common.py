"""The quadrotor study's settings, the definition of a stable run, and the helpers every section uses."""

from __future__ import annotations

import json
import math
import numbers
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..figures import save_figure

# The matrix the paper prints (Section IV) whose inverse maps u to (w1_dot, w2, w3);
# kept as text only to be *compared* with the derivation, never used for control.
PAPER_MATRIX_TEXT = "[[s_th, w1 c_th, 0], [-s_th, 0, -w1 c_th], [c_th c_phi, -w1 s_th c_phi, -w1 c_th s_phi]]"


#: R as printed in Section IV-A (λ = 3) and IV-B (λ = 10), for comparison only (the scenarios hold it too).
PAPER_R = {3.0: 119.868, 10.0: 2.88e3}


#: The paper's robustness claims (Section IV, last paragraphs), as stated.
PAPER_CLAIMS = {
    "two-level": {"noise_lambda": 1.0, "noise_claim": 0.7, "lambda_claim": "cannot afford λ ≥ 5"},
    "three-level": {"noise_lambda": 20.0, "noise_claim": 0.4, "lambda_claim": "can allow λ > 20"},
}


#: The figure formats written (PNG at 200 dpi for the report, PDF and SVG for a paper).
FORMATS = ("png", "pdf", "svg")


@dataclass(frozen=True)
class StudySettings:
    """What the experiments sweep, and the limits that define a run as stable (printed in the report).

    Attributes
    ----------
    lambdas : tuple of float
        Decay rates tried for "the largest λ each architecture affords".
    magnitudes : tuple of float
        Noise magnitudes tried for the noise-tolerance experiments.
    map_lambdas, map_magnitudes : tuple of float
        Grid of the λ × noise stability map (constant bias).
    attitude_limit : float
        Tilt limit (rad): a stable run keeps |θ| and |ψ| below it.  Default π/2: at a tilt of π/2 the thrust
        is horizontal (it cannot hold the vehicle up) and ψ = ±π/2 is the singular set of the design's input
        map (cos ψ = 0); beyond it the vehicle is upside down.
    thrust_limit : float
        Largest thrust per unit mass w1 (m/s²) a stable run may ask for.  Default 2g = 19.62: a thrust-to-weight
        ratio of 2, the usual minimum for a multirotor that must manoeuvre (hover takes w1 = g).  A thrust
        at or below zero is excluded by the model itself: w1 = 0 is the singular set of the input map, where
        a run stops with status ``singular``.
    error_fraction : float
        A stable run keeps ‖y − η‖ below this fraction of the length of the flight ‖z(tf) − z(t0)‖ (default
        0.25: for the paper's 8.12 m flight, 2.03 m; the nominal runs start 0.87 m off the plan).
    noise_rate : float
        Sample-and-hold rate of the sampled noise (Hz).
    seed : int
        Seed of the sampled noise where one seed is used.
    seeds : tuple of int
        Seeds of the sampled noise in the noise-tolerance experiment (stable = stable for all).

    The grids are stored sorted and without repeats; every value is checked (finite; λ > 0; magnitudes
    ≥ 0; seeds integers ≥ 0; limits > 0), with a ``ValueError`` that names the field.
    yaw_reference : float
        Yaw set point of the maneuver beyond the paper (rad).
    """

    lambdas: tuple[float, ...] = (1, 2, 3, 4, 5, 6, 8, 10, 15, 20, 30, 40)
    magnitudes: tuple[float, ...] = tuple(np.round(np.arange(0.0, 1.51, 0.05), 2))
    map_lambdas: tuple[float, ...] = (1, 2, 3, 5, 10, 20)
    map_magnitudes: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 1.0)
    attitude_limit: float = math.pi / 2
    thrust_limit: float = 2 * 9.81
    error_fraction: float = 0.25
    noise_rate: float = 100.0
    seed: int = 0
    seeds: tuple[int, ...] = (0, 1, 2)
    yaw_reference: float = 0.8

    def __post_init__(self):
        def number(name: str, v, *, positive: bool = True, integer: bool = False) -> float:
            ok = isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))
            if ok and integer:
                ok = float(v) == int(v) and int(v) >= 0
            if ok and positive:
                ok = float(v) > 0
            if not ok:
                what = "an integer >= 0" if integer else ("a finite number > 0" if positive else "a finite number")
                raise ValueError(f"StudySettings.{name} must be {what}, got {v!r}")
            return int(v) if integer else float(v)

        def grid(name: str, *, positive: bool, integer: bool = False) -> tuple:
            vals = getattr(self, name)
            if isinstance(vals, (str, bytes)) or not isinstance(vals, Sequence) or len(vals) == 0:
                raise ValueError(
                    f"StudySettings.{name} must be a non-empty sequence of numbers (e.g. (1, 3, 5)), got {vals!r}"
                )
            out = []
            for v in vals:
                x = number(f"{name} entry", v, positive=positive, integer=integer)
                if not positive and not integer and x < 0:
                    raise ValueError(f"StudySettings.{name} holds magnitudes, which must be >= 0, got {v!r}")
                out.append(x)
            return tuple(sorted(set(out)))  # sorted and without repeats: "largest" and "first failure" need order

        for name in ("lambdas", "map_lambdas"):
            object.__setattr__(self, name, grid(name, positive=True))
        for name in ("magnitudes", "map_magnitudes"):
            object.__setattr__(self, name, grid(name, positive=False))
        object.__setattr__(self, "seeds", grid("seeds", positive=False, integer=True))
        for name in ("attitude_limit", "thrust_limit", "error_fraction", "noise_rate"):
            object.__setattr__(self, name, number(name, getattr(self, name)))
        object.__setattr__(self, "seed", number("seed", self.seed, positive=False, integer=True))
        object.__setattr__(self, "yaw_reference", number("yaw_reference", self.yaw_reference, positive=False))

    @classmethod
    def quick(cls) -> StudySettings:
        """Smaller grids (for ``--quick``): the same definitions."""
        return cls(
            lambdas=(1, 3, 4, 5, 10, 20),
            magnitudes=(0.0, 0.1, 0.2, 0.4, 0.7, 1.0),
            map_lambdas=(1, 3, 10, 20),
            map_magnitudes=(0.0, 0.1, 0.4, 0.7),
            seeds=(0,),
        )

    def error_limit(self, flight: float) -> float:
        """The error limit (m) for a flight of length ``flight`` (m)."""
        return self.error_fraction * flight

    def definition(self, flight: float) -> str:
        """The definition of a stable run, as the report prints it."""
        return (
            "A run is **stable** (and a λ is **afforded**) when it reaches the end of the flight (tf) with status "
            f"`ok` "
            f"(no divergence: |x| < 1e6 and finite; no singularity of the input map: w1 > 0, cos ψ ≠ 0), keeps "
            f"|θ| and |ψ| below {self.attitude_limit:.4g} rad (tilt limit), asks for a thrust w1 of at most "
            f"{self.thrust_limit:.4g} m/s² (thrust-to-weight ratio {self.thrust_limit / 9.81:.3g}), and keeps "
            f"‖y − η‖ below {self.error_fraction:g} of the flight's length ({self.error_limit(flight):.3g} m of "
            f"{flight:.3g} m)."
        )


@dataclass
class Study:
    """What every section needs: the output folder, the scenarios, the settings, the shared design cache."""

    out: Path
    two: Any
    three: Any
    st: StudySettings
    flight: float
    cache: dict = field(default_factory=dict)
    executor: str = "batch"
    scheduler: Any = None


class Progress:
    def __init__(self, stream, total: int):
        self.stream, self.total, self.k, self.t0 = stream, total, 0, time.perf_counter()

    def step(self, msg: str) -> None:
        self.k += 1
        if self.stream is not None:
            el = time.perf_counter() - self.t0
            print(f"[{self.k}/{self.total}] {msg}  ({el:.1f} s)", file=self.stream, flush=True)


def stability_verdict(status: str, tilt: float, thrust: float, err: float, st: StudySettings, flight: float):
    """Whether a run is stable (see :meth:`StudySettings.definition`), and why not.

    Returns ``(stable, why)``: ``why`` is the run's status when it is not ``ok``; else the limit the run breaks
    by the largest factor (``attitude``, ``thrust`` or ``error``: value over limit, a NaN counting as broken
    without bound), so that a run that ends 10⁵ m off the plan is marked for its error, not for its tilt;
    else ``ok``.
    """
    if status != "ok":
        return False, status
    ratios = {
        "attitude": tilt / st.attitude_limit,
        "thrust": thrust / st.thrust_limit,
        "error": err / st.error_limit(flight),
    }
    broken = {k: (math.inf if r != r else r) for k, r in ratios.items() if not r <= 1.0}
    if not broken:
        return True, "ok"
    return False, max(broken, key=broken.get)


def violation(o: Mapping[str, Any], st: StudySettings, flight: float) -> str:
    """Why a run is not stable, with its margin: the value against the limit it breaks (:func:`stability_verdict`)."""
    why = o["why"]
    if why == "ok":
        return "stable"
    if why not in ("attitude", "thrust", "error"):
        return f"status {why}"
    value, limit, what, unit = {
        "attitude": (o["max_tilt"], st.attitude_limit, "tilt", "rad"),
        "thrust": (o["max_thrust"], st.thrust_limit, "thrust", "m/s²"),
        "error": (o["max_output_error"], st.error_limit(flight), "max ‖y − η‖", "m"),
    }[why]
    r = value / limit
    by = f"{r:.3g}× the limit" if r >= 2 else f"{100 * (r - 1):+.1f} %"
    return f"{what} {value:.4g} {unit} vs limit {limit:.4g} {unit} ({by})"


def limits_met(o: Mapping[str, Any], st: StudySettings, flight: float) -> dict:
    """Each limit on its own, for a run's record (status ok assumed separately)."""
    return {
        "attitude": bool(o["max_tilt"] <= st.attitude_limit),
        "thrust": bool(o["max_thrust"] <= st.thrust_limit),
        "error": bool(o["max_output_error"] <= st.error_limit(flight)),
    }


def run_record(res, st: StudySettings, flight: float) -> dict:
    tilt = float(max(np.max(np.abs(res.state("theta"))), np.max(np.abs(res.state("psi"))))) if res.t.size else math.nan
    err = res.max_output_error
    thrust = float(np.nanmax(np.abs(res.w[:, 0]))) if res.w.size else math.nan
    stable, why = stability_verdict(res.status.value, tilt, thrust, err, st, flight)
    out = {
        "status": res.status.value,
        "t_stop": res.t_stop,
        "stable": stable,
        "why": why,
        "max_output_error": err,
        "final_output_error": res.final_output_error,
        "bound": res.bound,
        "bound_initial": res.bound_initial,
        "bound_gamma": res.bound_gamma,
        "bound_held": res.bound_held,
        "max_tilt": tilt,
        "max_thrust": thrust,
        "min_thrust": float(np.nanmin(res.w[:, 0])) if res.w.size else math.nan,
        "max_abs_yaw": float(np.max(np.abs(res.state("phi")))) if res.t.size else math.nan,
        "method": res.method,
    }
    late = res.t >= res.t[0] + 0.5 * (res.t[-1] - res.t[0]) if res.t.size else np.zeros(0, dtype=bool)
    out["late_max_output_error"] = float(np.max(res.output_error[late])) if np.any(late) else math.nan
    if res.tracking_error is not None:
        out["late_max_tracking_error"] = float(np.max(res.tracking_error[late])) if np.any(late) else math.nan
        out["max_tracking_error"] = res.max_tracking_error
        out["final_tracking_error"] = float(res.tracking_error[-1]) if res.t.size else math.nan
        out["max_reference_error"] = float(np.max(res.reference_error)) if res.t.size else math.nan
    return out


def noise_text(kind: str, st: StudySettings) -> str:
    if kind == "constant":
        return (
            "constant bias +a added to every one of the 12 measured plant states "
            "(not the compensator states w1, w1_dot)"
        )
    return (
        f"uniform noise in [−a, a], independent per state, sampled and held at {st.noise_rate:g} Hz, "
        "on the 12 measured plant states"
    )


def save_figures(fig, s: Study, stem: str) -> str:
    """Write a figure as PNG (200 dpi), PDF and SVG; returns the PNG's name (for the report)."""
    return save_figure(fig, s.out, stem, dpi=200, formats=FORMATS)[0]


def jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None  # JSON has no NaN: null (a run that did not give the number)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, complex):
        return [obj.real, obj.imag]
    return obj


def params_id(params: Mapping[str, Any]) -> str:
    """A run's parameters as a key (the plain values a sweep's grid holds: floats, words, noise mappings)."""
    return json.dumps(params, sort_keys=True)


def files_text(files: Sequence[str]) -> str:
    """``a``, ``b`` and ``c`` (file names in the report's code style)."""
    names = [f"`{f}`" for f in files]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def largest_passing(values: Sequence[float], ok: Sequence[bool]) -> float | None:
    """Largest value such that it and every smaller tried value passed."""
    best = None
    for v, good in sorted(zip(values, ok)):
        if not good:
            break
        best = v
    return best


def at_least(best: float | None, values: Sequence[float]) -> str:
    """A largest value as the report prints it: ``≥ top`` when it is the top of the grid (nothing failed)."""
    if best is None:
        return "none"
    return f"≥ {best:g} (grid top)" if best == max(values) else f"{best:g}"


#: The marks of the runs that break a limit, in the figures of the experiments (the same marker in every panel).
LIMIT_MARKS = {"attitude": "tilt limit", "thrust": "thrust limit", "error": "error limit"}


MARKS = tuple(LIMIT_MARKS.values())


def sweep_outcome(st: StudySettings, flight: float):
    """``outcome=`` of :func:`~hierflat.sweeps.plot_sweep`: ``ok`` for a stable run, else the limit it breaks."""
    marks = LIMIT_MARKS

    def outcome(row) -> str:
        stable, why = stability_verdict(
            row["status"], max(row["peak_abs_theta"], row["peak_abs_psi"]), row["peak_w1"], row["max_error"], st,
            flight,
        )  # fmt: skip
        return "ok" if stable else marks.get(why, why)

    return outcome

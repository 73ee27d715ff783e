"""Running one design's runs: the noise and start state of each run, the compiled batch or one run at a time."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .failures import _describe, _InfraFailure, _is_infrastructure
from .grid import _design_changes, _split
from .rows import _error_row, _result_row


def _noise_for(run: Mapping[str, Any], base_noise):
    """The noise object of a run (None: no noise) from its parameters and the scenario's noise."""
    from ..noise import ConstantBias, GaussianNoise, UniformNoise
    from ..scenario import _as_data

    if "noise" in run:
        spec = run["noise"]
        if spec is None:
            return None
        kind = spec.get("kind")
        if kind == "constant":
            return ConstantBias(spec["value"])
        if kind == "uniform":
            return UniformNoise(spec["magnitude"], rate=float(spec.get("rate", 100.0)), seed=int(spec.get("seed", 0)))
        return GaussianNoise(spec["std"], rate=float(spec.get("rate", 100.0)), seed=int(spec.get("seed", 0)))
    keys = ("noise_kind", "noise_magnitude", "noise_rate", "seed")
    if not any(k in run for k in keys):
        return base_noise
    bspec = _as_data(base_noise) if base_noise is not None else {}
    kind = run.get("noise_kind", bspec.get("kind"))
    if kind is None:
        raise ValueError(
            "the base scenario has no noise and the grid gives no noise_kind; add noise_kind to the grid "
            "(none, constant, uniform, gaussian)"
        )
    if kind == "none":
        return None
    amp_key = {"constant": "value", "uniform": "magnitude", "gaussian": "std"}[kind]
    if "noise_magnitude" in run:
        amp = run["noise_magnitude"]
    elif bspec.get("kind") == kind:
        amp = bspec[amp_key]
    else:
        raise ValueError(f"noise_kind {kind!r} needs a magnitude: add noise_magnitude to the grid")
    rate = float(run.get("noise_rate", bspec.get("rate", 100.0)))
    seed = int(run.get("seed", bspec.get("seed", 0)))
    if kind == "constant":
        return ConstantBias(amp)
    if kind == "uniform":
        return UniformNoise(amp, rate=rate, seed=seed)
    return GaussianNoise(amp, rate=rate, seed=seed)


def _x0_for(run: Mapping[str, Any], built, names: Sequence[str] | None = None) -> np.ndarray:
    """The start state of a run: the scenario's x0 with the run's offsets and perturbation."""
    x0 = np.array(built.x0, dtype=float)
    names = list(built.linearization.extended_system.state_names) if names is None else list(names)
    if "x0" in run:
        v = np.asarray(run["x0"], dtype=float).ravel()
        if v.size != x0.size:
            raise ValueError(f"grid parameter 'x0': has {v.size} components, expected {x0.size} ({names})")
        return v
    for k, v in run.items():
        if k.startswith("x0_offset."):
            nm = k.split(".", 1)[1]
            if nm not in names:
                raise ValueError(f"grid parameter {k!r}: no state {nm!r}; states: {names}")
            x0[names.index(nm)] += float(v)
    a = float(run.get("x0_perturbation", 0.0))
    if a > 0:
        rng = np.random.default_rng(int(run.get("x0_seed", run.get("seed", 0))))
        n0 = built.plant.n
        x0[:n0] += rng.uniform(-a, a, n0)
    return x0


def _run_group(scenario, design: Mapping, runs: Sequence[tuple[str, dict]], cache: dict, threads: int | None,
               on_rows=None) -> list[dict]:  # fmt: skip
    """Build one design and run its runs (compiled batch when possible); one row dict per run."""
    from ..engine import RunSpec, simulate_batch, unsupported_reason
    from ..simulation import Status

    rows: list[dict] = []
    t0 = time.perf_counter()
    try:
        sc = scenario.with_changes(**_design_changes(design)) if design else scenario
        built = sc.build(cache)
    except Exception as exc:  # a design failure is this group's status, never the sweep's end
        if _is_infrastructure(exc):
            raise _InfraFailure(_describe(exc)) from exc
        wall = (time.perf_counter() - t0) / max(len(runs), 1)
        rows = [_error_row(k, p, exc, wall) for k, p in runs]
        if on_rows is not None:
            on_rows(rows)
        return rows
    kw = built.simulate_kwargs
    n_plant = built.plant.n
    names = built.linearization.extended_system.state_names
    prepared = []
    for k, p in runs:
        t1 = time.perf_counter()
        try:
            _, run = _split(p)
            prepared.append((k, p, _x0_for(run, built, names), _noise_for(run, kw["noise"])))
        except Exception as exc:
            if _is_infrastructure(exc):
                raise _InfraFailure(_describe(exc)) from exc
            rows.append(_error_row(k, p, exc, time.perf_counter() - t1))
    ctl = built.controller
    compiled = kw["method"] in ("auto", "compiled")
    compiled = compiled and unsupported_reason(ctl, kw["disturbance"], built.t_span[1]) is None
    if compiled and prepared:
        specs = [RunSpec(ctl, x0, noise=nz, disturbance=kw["disturbance"]) for _, _, x0, nz in prepared]
        t1 = time.perf_counter()
        try:
            res = simulate_batch(
                built.plant,
                specs,
                built.t_span,
                t_eval=kw["t_eval"],
                rtol=kw["rtol"],
                atol=kw["atol"],
                noise_on_compensator=kw["noise_on_compensator"],
                divergence_limit=kw["divergence_limit"],
                max_step=kw["max_step"],
                threads=threads,
            )
        except Exception as exc:  # e.g. a bad noise value in one run: run them one by one to find it
            if _is_infrastructure(exc):
                raise _InfraFailure(_describe(exc)) from exc
            compiled = False
        else:
            wall = time.perf_counter() - t1
            share = res.rhs_evaluations / max(int(res.rhs_evaluations.sum()), 1)
            for i, (k, p, _, _) in enumerate(prepared):
                rows.append(_result_row(
                    k, p, status=res.status[i].value, message=res.message[i], arch=res.architecture[i],
                    final=res.final_output_error[i], mx=res.max_output_error[i], bound=res.bound[i],
                    held=res.bound_held[i], max_trk=res.max_tracking_error[i], fin_trk=res.final_tracking_error[i],
                    t_stop=res.t_stop[i], peaks_w=res.peak_inputs[i], peaks_x=res.peak_states[i, :n_plant],
                    nfev=res.rhs_evaluations[i], wall=wall * share[i],
                ))  # fmt: skip
    if not compiled:
        from ..errors import SingularityError

        for k, p, x0, nz in prepared:
            t1 = time.perf_counter()
            try:
                r = built.run(x0=x0, noise=nz)
            except SingularityError as exc:
                rows.append({**_error_row(k, p, exc, time.perf_counter() - t1), "status": "singular"})
                continue
            except Exception as exc:
                if _is_infrastructure(exc):
                    raise _InfraFailure(_describe(exc)) from exc
                rows.append(_error_row(k, p, exc, time.perf_counter() - t1))
                continue
            three = r.tracking_error is not None
            rows.append(_result_row(
                k, p, status=r.status.value, message=r.message, arch=r.architecture, final=r.final_output_error,
                mx=r.max_output_error, bound=r.bound, held=r.bound_held and r.status is Status.OK,
                max_trk=r.max_tracking_error if three else math.nan,
                fin_trk=float(r.tracking_error[-1]) if three and r.tracking_error.size else math.nan,
                t_stop=r.t_stop,
                peaks_w=np.nanmax(np.abs(r.w), axis=0) if r.w.shape[0] else np.full(r.w.shape[1], math.nan),
                peaks_x=np.max(np.abs(r.x[:, :n_plant]), axis=0) if r.x.shape[0] else np.full(n_plant, math.nan),
                nfev=r.rhs_evaluations, wall=time.perf_counter() - t1,
            ))  # fmt: skip
    if on_rows is not None:
        on_rows(rows)
    return rows

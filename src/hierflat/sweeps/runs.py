"""Running one design's runs: the noise and start state of each run, the compiled batch or one run at a time."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .grid import _design_changes, _noise_kinds, _split
from .rows import _error_row, _result_row
from .user import _raise_if_infrastructure, _run_user


def _noise_for(run: Mapping[str, Any], base_noise):
    """The noise object of a run (None: no noise) from its parameters and the scenario's noise.

    ``noise`` is a whole specification (as in a scenario file); otherwise ``noise_kind`` (default: the
    base scenario's kind) names a registered model, ``noise_magnitude`` sets its ``magnitude_parameter``
    (default: the base scenario's, for its own kind), ``noise_rate`` and ``seed`` its ``rate`` and
    ``seed`` where the model has them (default: the base scenario's, else the model's defaults); its
    other parameters are the base scenario's when the kind is the same, else the model's defaults.
    """
    from ..noise import noise_class, noise_from_data

    if "noise" in run:
        return noise_from_data(run["noise"])
    keys = ("noise_kind", "noise_magnitude", "noise_rate", "seed")
    if not any(k in run for k in keys):
        return base_noise
    bspec = base_noise.to_data() if base_noise is not None else {}
    kind = run.get("noise_kind", bspec.get("kind"))
    if kind is None:
        raise ValueError(
            "the base scenario has no noise and the grid gives no noise_kind; add noise_kind to the grid "
            f"({', '.join(_noise_kinds())})"
        )
    if kind == "none":
        return None
    cls = noise_class(kind)
    data = dict(bspec) if bspec.get("kind") == kind else {"kind": kind}
    if "noise_magnitude" in run:
        data[cls.magnitude_parameter] = run["noise_magnitude"]
    elif bspec.get("kind") != kind:
        raise ValueError(f"noise_kind {kind!r} needs a magnitude: add noise_magnitude to the grid")
    defaults = {p.name: p.default for p in cls.parameters}
    for name, key, cast in (("rate", "noise_rate", float), ("seed", "seed", int)):
        if name in defaults:
            value = run.get(key, bspec.get(name, defaults[name]))
            if value is not None:
                data[name] = cast(value)
    return cls.from_data(data)


def _x0_for(
    run: Mapping[str, Any], built, names: Sequence[str] | None = None, *, plant_only: bool = False
) -> np.ndarray:
    """The start state of a run: the scenario's x0 with the run's offsets and perturbation.

    ``plant_only``: of the plant's own states (the first ``plant.n`` of the scenario's x0; a controller of the
    user's own), else of the extended system (plant and compensator states).
    """
    if plant_only:
        x0 = np.array(built.x0[: built.plant.n], dtype=float)
        names = list(built.plant.state_names)
    else:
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
               on_rows=None, controller=None) -> list[dict]:  # fmt: skip
    """Build one design and run its runs (compiled batch when possible); one row dict per run.

    With ``controller`` (a factory of a controller of the user's own, see :mod:`~hierflat.sweeps.user`),
    the runs are those of ``controller(built)``, one at a time through ``simulate``.  A failure of the
    design, of a run's inputs or of a run is that run's row; a failure outside the runs (see
    :func:`~hierflat.sweeps.failures._is_infrastructure`) raises ``_InfraFailure`` instead.
    """
    t0 = time.perf_counter()
    try:
        sc = scenario.with_changes(**_design_changes(design)) if design else scenario
        built = sc.build(cache)
    except Exception as exc:  # a design failure is this group's status, never the sweep's end
        _raise_if_infrastructure(exc)
        wall = (time.perf_counter() - t0) / max(len(runs), 1)
        rows = [_error_row(k, p, exc, wall) for k, p in runs]
    else:
        rows, prepared = _prepare(built, runs, plant_only=controller is not None)
        if controller is not None:
            rows += _run_user(built, controller, prepared)
        elif sc.robust is not None or built.workspace is not None:
            # each run's robust bound, or its distance to the obstacles, is checked on its trajectory: one at a time
            rows += _run_each(built, prepared, robust=sc.robust is not None, obstacles=built.workspace is not None)
        else:
            done = _run_compiled(built, prepared, threads)
            rows += _run_each(built, prepared) if done is None else done
    if on_rows is not None:
        on_rows(rows)
    return rows


def _prepare(built, runs: Sequence[tuple[str, dict]], plant_only: bool = False) -> tuple[list[dict], list[tuple]]:
    """The start state and noise of each run: ``(error rows, [(key, params, x0, noise), ...])``.

    A run whose start state or noise cannot be made (e.g. an offset of a state the model lacks) gets an
    error row instead.  ``plant_only``: start states of the plant's own states (see :func:`_x0_for`).
    """
    kw = built.simulate_kwargs
    names = built.linearization.extended_system.state_names
    rows: list[dict] = []
    prepared = []
    for k, p in runs:
        t1 = time.perf_counter()
        try:
            _, run = _split(p)
            x0 = _x0_for(run, built, names, plant_only=plant_only)
            prepared.append((k, p, x0, _noise_for(run, kw["noise"])))
        except Exception as exc:
            _raise_if_infrastructure(exc)
            rows.append(_error_row(k, p, exc, time.perf_counter() - t1))
    return rows, prepared


def _run_compiled(built, prepared: Sequence[tuple], threads: int | None) -> list[dict] | None:
    """The rows of the runs integrated together by the compiled batch kernel; None when they cannot be.

    None when the scenario's method or controller is not for the kernel, or when the batch raised (e.g. a
    bad noise value in one run: the runs are then done one by one to find it).  The batch's wall time is
    shared among the runs in proportion to their right-hand-side evaluations.
    """
    from ..engine import RunSpec, simulate_batch, unsupported_reason

    kw = built.simulate_kwargs
    ctl = built.controller
    if kw["method"] not in ("auto", "compiled"):
        return None
    if unsupported_reason(ctl, kw["disturbance"], built.t_span[1]) is not None or not prepared:
        return None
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
    except Exception as exc:
        _raise_if_infrastructure(exc)
        return None
    wall = time.perf_counter() - t1
    share = res.rhs_evaluations / max(int(res.rhs_evaluations.sum()), 1)
    n_plant = built.plant.n
    return [
        _result_row(k, p, res, index=i, n_plant=n_plant, wall=wall * share[i])
        for i, (k, p, _, _) in enumerate(prepared)
    ]


def _run_each(built, prepared: Sequence[tuple], robust: bool = False, obstacles: bool = False) -> list[dict]:
    """The rows of the runs done one at a time with the scenario's method (a singular start is ``singular``).

    ``robust``: each row also gets the run's robust bound (the scenario's ``robust`` field, see
    :func:`hierflat.scenario.report.robust_record`): ``robust_bound``, ``robust_held`` (the run finished, stayed
    in the region and under the bound), ``robust_region_held`` and ``robust_error`` (what stopped the bound).
    The certificate of each noise bound is computed once for the design's runs.  ``obstacles``: each row also
    gets the run's ``min_distance`` to the scenario's obstacles, the plan's ``certified_clearance`` and whether
    the run stayed ``within_margin`` (a ``reach_avoid`` plan; blank otherwise) and ``touched`` an obstacle.
    """
    from ..errors import SingularityError
    from ..scenario.report import clearance_record, robust_record

    n_plant = built.plant.n
    certificates: dict = {}
    rows: list[dict] = []
    for k, p, x0, nz in prepared:
        t1 = time.perf_counter()
        try:
            r = built.run(x0=x0, noise=nz)
        except SingularityError as exc:
            rows.append({**_error_row(k, p, exc, time.perf_counter() - t1), "status": "singular"})
            continue
        except Exception as exc:
            _raise_if_infrastructure(exc)
            rows.append(_error_row(k, p, exc, time.perf_counter() - t1))
            continue
        row = _result_row(k, p, r, n_plant=n_plant, wall=time.perf_counter() - t1)
        if robust:
            rec = robust_record(built.scenario, built, r, x0=x0, noise=nz, certificates=certificates)
            row.update(robust_bound=rec["bound"], robust_held=rec["held"], robust_region_held=rec["region_held"],
                       robust_error=rec["error"] or "")  # fmt: skip
            row["wall_time"] = time.perf_counter() - t1
        if obstacles:
            rec = clearance_record(built, r)
            row.update(min_distance=rec["min_distance"], certified_clearance=rec["certified_clearance"],
                       within_margin=rec.get("within_margin"), touched=rec["touched"])  # fmt: skip
        rows.append(row)
    return rows

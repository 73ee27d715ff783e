"""Running the scenarios of a file: figures, JSON records and the report (:func:`run_file`)."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Mapping, MutableMapping, Sequence
from pathlib import Path
from typing import Any

from ..simulation import Result
from .errors import ScenarioError, _suggest
from .loader import load_scenarios
from .report import _record, _report


def run_file(
    source: str | Path | Mapping[str, Any],
    out_dir: str | Path,
    names: Sequence[str] | None = None,
    stream=sys.stderr,
    *,
    cache: MutableMapping | None = None,
    keep_going: bool = False,
    allow_import: bool = False,
) -> dict[str, Result]:
    """Run the scenarios of a file; write ``<name>.png``, ``<name>.json`` and ``report.md``.

    Parameters
    ----------
    source : path, str or dict
        As for :func:`load_scenarios`.
    out_dir : path
        Output folder (created).
    names : sequence of str, optional
        Run only these scenarios (default: all, in the file's order).
    stream : file or None
        Where the progress line of each scenario goes (None: silent).
    cache : dict, optional
        Shared across the scenarios (and across calls if given), see :meth:`Scenario.build`.
    keep_going : bool
        When a scenario fails to build or run: record the error in its JSON
        and in the report and go on (True), or raise (False, the default).
    allow_import : bool
        As for :func:`load_scenarios` (``model: "package.module:function"``).

    Returns
    -------
    dict of str to Result
        The scenarios that ran (runs that diverged included; they have a status).

    Examples
    --------
    >>> results = run_file("paper_quadrotor", "results/paper")     # doctest: +SKIP
    [1/2] two_level: ok, bound (7) = 1.967 held, max ||y - eta|| = 0.866 (build 1.06 s, run ...)
    [2/2] three_level: ok, bound (7) = 0.1118 held, max ||y - eta|| = 1.495, max ||y - y_d|| = 1.555 (...)
    """
    t_all = time.perf_counter()
    scenarios = load_scenarios(source, allow_import=allow_import)
    label = next(iter(scenarios.values())).source
    if names is not None:
        if isinstance(names, str):
            names = [names]
        for n in names:
            if n not in scenarios:
                raise ScenarioError(
                    f"no scenario {n!r} in {label}; {_suggest(n, list(scenarios))}scenarios: {', '.join(scenarios)}"
                )
        chosen = {n: scenarios[n] for n in dict.fromkeys(names)}
    else:
        chosen = scenarios
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = {} if cache is None else cache
    results: dict[str, Result] = {}
    records = []
    import matplotlib.pyplot as plt

    for i, (name, sc) in enumerate(chosen.items(), 1):
        t0 = time.perf_counter()
        built = res = None
        error = None
        try:
            built = sc.build(cache)
            res = built.run()
        except Exception as exc:
            if not keep_going:
                raise
            error = f"{type(exc).__name__}: {exc}"
        timing = {"build_s": None if built is None else built.build_time, "total_s": time.perf_counter() - t0}
        if res is not None:
            fig = res.plot(title=f"{name}: {res.architecture}, {res.status.value}, bound (7) = {res.bound:.3g}")
            try:
                fig.savefig(out / f"{name}.png", dpi=110)
            finally:
                plt.close(fig)
            results[name] = res
        rec = _record(sc, built, res, error, timing)
        (out / f"{name}.json").write_text(json.dumps(rec, indent=2, allow_nan=False), encoding="utf-8")
        records.append(rec)
        if stream is not None:
            if res is None:
                line = f"error: {error}"
            else:
                held = "held" if res.bound_held else "NOT held"
                line = f"{res.status.value}, bound (7) = {res.bound:.4g} {held}"
                line += f", max ||y - eta|| = {res.max_output_error:.4g}"
                if res.tracking_error is not None:
                    line += f", max ||y - y_d|| = {res.max_tracking_error:.4g}"
                obs = rec.get("obstacles")
                if obs is not None:
                    cert = obs.get("certified_clearance")
                    line += (f", closest approach to an obstacle {obs['min_distance']:.3g}"
                             + (f" (certified clearance beyond the margin {cert:.3g})" if cert is not None else "")
                             + (" TOUCHED" if obs["touched"] else ""))  # fmt: skip
                rob = rec.get("robust")
                if rob is not None:
                    line += (f", robust bound {rob['bound']:.4g} {'held' if rob['held'] else 'NOT held'}"
                             if not rob.get("error") else ", no robust bound (see the report)")  # fmt: skip
                line += f" (build {timing['build_s']:.2f} s, run {res.wall_time * 1e3:.1f} ms)"
            print(f"[{i}/{len(chosen)}] {name}: {line}", file=stream, flush=True)
    _report(out / "report.md", label, records, time.perf_counter() - t_all)
    return results

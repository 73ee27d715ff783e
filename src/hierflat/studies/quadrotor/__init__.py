"""Reproduction of the paper's Section IV (the quadrotor), and beyond.

``hierflat reproduce quadrotor`` runs :func:`reproduce`, which writes to an
output folder:

* ``report.md`` and ``report.html`` (figures embedded).  Its first section,
  "Paper vs hierflat", lists every number and claim of Section IV with the
  value hierflat computes, the difference and a verdict; then the inputs of
  the study, the linearization, the simulation functions and the bound (7),
  Figs. 4 and 5 flown with the paper's design (printed K_b and R) and with
  hierflat's eq. (6) design beside them, the paper's claims run as
  experiments with stated physical limits, what goes beyond the paper, the
  errata (each with the computation that shows it) and the provenance;
* ``summary.json`` — all of it, machine readable; every number of the
  "Paper vs hierflat" table names the field it comes from;
* figures as PNG (200 dpi), PDF and SVG: the flights, their output error
  against the bound (7), the experiments' sweeps (drawn by
  :func:`hierflat.sweeps.plot_sweep`), the yaw maneuver and the planned
  trajectory;
* ``sweeps/`` — the runs of the experiments, one sweep file (CSV) per
  experiment and architecture, run with :func:`hierflat.sweeps.sweep`
  (``executor`` / ``scheduler`` choose where: this machine or a Dask
  cluster); ``hierflat plot`` draws them.

The scenarios come from the shipped scenario file ``paper_quadrotor.yaml``
(see :mod:`hierflat.scenario`); nothing here types in a result.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..provenance import provenance
from ..report import Document
from ._beyond import planning_section, yaw_section
from ._claims import lambda_section, map_section, noise_section, robustness_section, same_lambda_section
from ._common import Progress, Study, StudySettings, jsonable
from ._designs import figures_section, inputs_section, linearization_section, simfunction_section
from ._obstacles import obstacles_section
from ._summary import check_readme, paper_vs_hierflat_section, provenance_section, update_readme
from .errata import errata_section

__all__ = ["StudySettings", "check_readme", "reproduce", "update_readme"]


# --------------------------------------------------------------------------- the study
def reproduce(
    out_dir: str | Path = "results",
    *,
    quick: bool = False,
    settings: StudySettings | None = None,
    stream=sys.stderr,
    executor: str = "batch",
    scheduler=None,
    command: str | None = None,
) -> dict:
    """Run the quadrotor study and write figures, ``report.md``/``.html`` and ``summary.json``.

    Parameters
    ----------
    out_dir : path
        Output folder (created).
    quick : bool
        Smaller grids (runs in well under a minute once kernels are compiled).
    settings : StudySettings, optional
        Override the grids and the limits that define a stable run.
    stream : file or None
        Progress lines (``None``: silent).
    executor, scheduler
        Where the experiments' sweeps run (see :func:`hierflat.sweeps.sweep`): ``"batch"`` (default, this
        process, all cores), ``"processes"``, or ``"dask"`` with a scheduler address (``tcp://host:8786``).
    command : str, optional
        The command line recorded in the provenance (default: this call).

    Returns
    -------
    dict
        The summary written to ``summary.json``.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    t_start = time.perf_counter()
    if executor not in ("batch", "processes", "dask"):
        raise ValueError(f"executor must be 'batch', 'processes' or 'dask', got {executor!r}")
    if (executor == "dask") != (scheduler is not None):
        raise ValueError(
            "a Dask scheduler goes with executor='dask' and only with it: give both (scheduler='tcp://host:8786') "
            "or neither (on the command line: --scheduler tcp://HOST:PORT)"
        )
    st = settings or (StudySettings.quick() if quick else StudySettings())
    if settings is not None and not isinstance(settings, StudySettings):
        raise TypeError(f"settings must be a StudySettings, got {type(settings).__name__}")
    client = None
    if executor == "dask" and isinstance(scheduler, (str, os.PathLike)):
        from ...sweeps.executors import connect_scheduler

        client = scheduler = connect_scheduler(str(scheduler))  # unreachable: fails here, before anything is written
    try:
        return _reproduce(out_dir, quick, st, settings is not None, stream, executor, scheduler, command, t_start)
    except KeyboardInterrupt as exc:
        exc.add_note(
            f"the study was interrupted: {out_dir} holds the figures and sweep files written so far, and no report "
            "(report.md and summary.json are written last); run it again to write them all"
        )
        raise
    finally:
        if client is not None:
            client.close()


def _reproduce(out_dir, quick: bool, st: StudySettings, custom: bool, stream, executor, scheduler, command,
               t_start: float) -> dict:  # fmt: skip
    from ...scenario import load_scenarios

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name in ("report.md", "report.html", "summary.json"):  # an earlier run's: never left beside new figures
        (out / name).unlink(missing_ok=True)
    scen = load_scenarios("paper_quadrotor")
    two, three = scen["two_level"], scen["three_level"]
    plan = two.plan
    flight = float(np.linalg.norm(np.subtract(plan["zf"], plan["z0"], dtype=float)))
    s = Study(out=out, two=two, three=three, st=st, flight=flight, executor=executor, scheduler=scheduler)
    summary: dict = {"settings": asdict(st), "quick": bool(quick), "flight_length": flight}
    doc = Document("hierflat: the quadrotor study of Section IV, reproduced")

    yaw_doc = Document(doc.title)  # (section 9 runs before section 8, whose robustness claim uses its runs)
    steps = (
        ("inputs, and linearizing the small-yaw and full models",
         lambda: (inputs_section(doc, summary, s), linearization_section(doc, summary, quick))),
        ("simulation functions: the paper's designs, eq. (6) and synthesized designs",
         lambda: simfunction_section(doc, summary, s)),
        ("Figs. 4 and 5: the paper's design and hierflat's eq. (6) design", lambda: figures_section(doc, summary, s)),
        ("claim: the largest λ each architecture affords", lambda: lambda_section(doc, summary, s)),
        ("claim: the largest measurement noise each architecture stays stable under",
         lambda: noise_section(doc, summary, s)),
        ("λ × noise stability map", lambda: map_section(doc, summary, s)),
        ("beyond the paper: a yaw maneuver on the exact model", lambda: yaw_section(yaw_doc, summary, s)),
        ("claims: the same λ gives the same bound; three-level is more robust",
         lambda: (same_lambda_section(doc, summary, s), robustness_section(doc, summary, s),
                  doc.blocks.extend(yaw_doc.blocks))),
        ("beyond the paper: a planned trajectory within thrust and tilt limits",
         lambda: planning_section(doc, summary, s)),
        ("beyond the paper: certified planning through a window and a forest",
         lambda: obstacles_section(doc, summary, s)),
        ("errata", lambda: errata_section(doc, summary, s)),
    )  # fmt: skip
    prog = Progress(stream, len(steps) + 1)
    for message, run in steps:
        prog.step(message)
        run()

    prog.step(f"writing the report to {out}/")
    seconds = time.perf_counter() - t_start
    summary["seconds"] = seconds
    cmd = command or (
        "hierflat.studies.quadrotor.reproduce(settings=...)"
        if custom
        else "hierflat reproduce quadrotor" + (" --quick" if quick else "")
    )
    summary["provenance"] = provenance(
        cmd,
        quick=bool(quick),
        seconds=round(seconds, 1),
        solver={k: two.solver[k] for k in ("method", "rtol", "atol")},
        grids="custom settings" if custom else ("quick" if quick else "full"),
        sweep_executor=executor,
        scheduler=None if scheduler is None else str(getattr(scheduler, "scheduler_address", None) or scheduler),
        integrator=summary["fig4_two_level"]["method"],
    )
    head = Document(doc.title)
    paper_vs_hierflat_section(head, summary)
    doc.blocks = head.blocks + doc.blocks
    provenance_section(doc, summary)
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2))
    doc.write(out)
    return summary

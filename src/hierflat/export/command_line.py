"""``hierflat export c SCENARIO --scenario NAME --out DIR``: a scenario's controller as C99, built and checked."""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

__all__ = ["add_export_arguments", "cli_export"]


def add_export_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Arguments of ``hierflat export``."""
    from ..scenario import add_allow_import_argument

    kinds = parser.add_subparsers(dest="target", required=True, metavar="TARGET")
    c = kinds.add_parser(
        "c",
        help="self-contained C99 of a scenario's controller (NAME.h, NAME.c, Makefile, CMakeLists.txt, README.md), "
        "checked against the Python controller with the system C compiler",
    )
    c.add_argument("file", help="scenario file (YAML), or the name of a shipped one (e.g. paper_quadrotor)")
    c.add_argument("--scenario", "-s", required=True, metavar="NAME", help="the scenario whose controller to export")
    c.add_argument("--out", required=True, metavar="DIR", help="folder to write (created if missing)")
    c.add_argument(
        "--name",
        default=None,
        help="prefix of the files and C functions (default: the file's and the scenario's names, e.g. "
        "paper_quadrotor_two_level)",
    )
    c.add_argument("--precision", choices=["double", "float"], default="double", help="C type (default: double)")
    c.add_argument("--no-check", action="store_true", help="write the files only (no build, no comparison)")
    c.add_argument(
        "--sil",
        type=float,
        default=None,
        metavar="HZ",
        help="afterwards, fly the scenario's plant with the C controller at HZ (software in the loop) and report "
        "the bound (7) and how far the run moved from the continuous-time one",
    )
    add_allow_import_argument(c)
    return parser


def cli_export(args: argparse.Namespace) -> int:
    """Run ``hierflat export c``; returns the exit code (errors are raised for the CLI's handler)."""
    from ..scenario import load_scenarios
    from ..sim.emit_c import check_c_name
    from .c import export_c

    t0 = time.perf_counter()
    if args.name is not None:
        name = args.name
    else:  # (distinct per model and scenario: two exports in one firmware must not share their names)
        stem = Path(str(args.file)).name.removesuffix(".yaml").removesuffix(".yml")
        name = re.sub(r"[^A-Za-z0-9_]", "_", f"{stem}_{args.scenario}")[:31].strip("_") or "controller"
        if not name[0].isalpha():
            name = "c" + name[:30]
        try:
            check_c_name(name)
        except ValueError:
            raise ValueError(
                f"the default name {name!r} (from the file's and the scenario's names) is not a usable C "
                f"identifier; give --name (a letter, then letters, digits or _)"
            ) from None
    scenarios = load_scenarios(args.file, allow_import=bool(args.allow_import))
    if args.scenario not in scenarios:
        raise LookupError(f"{args.file} has no scenario {args.scenario!r}; it has {sorted(scenarios)}")
    built = scenarios[args.scenario].build()
    units = dict(getattr(built.plant, "units", {}) or {})
    exp = export_c(built.controller, args.out, name=name, precision=args.precision, x0=built.x0,
                   check=not args.no_check, units=units)  # fmt: skip
    print(exp.summary())
    if args.sil is not None:
        res = exp.software_in_the_loop(built.plant, built.x0, rate=args.sil)
        print(res.summary())
    print(f"build it with: make -C {args.out}   (see {args.out}/README.md; {time.perf_counter() - t0:.1f} s)")
    if exp.check is None and not args.no_check:
        print(f"hierflat: warning: {exp.note}", file=sys.stderr)
    return 0

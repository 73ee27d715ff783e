"""The ``hierflat run`` command: its arguments, its exit codes and its messages."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from .errors import ScenarioError
from .loader import load_scenarios
from .runner import run_file


def add_run_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the arguments of ``hierflat run`` to ``parser`` (see :func:`cli_run`)."""
    parser.add_argument("file", help="scenario file (YAML), or the name of a shipped one (e.g. paper_quadrotor)")
    parser.add_argument(
        "--scenario", "-s", action="extend", nargs="+", metavar="NAME", default=None,
        help="run only these scenarios (repeatable; default: all)",
    )  # fmt: skip
    parser.add_argument("--out", default=None, help="output folder (default: results/<file name>)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    add_allow_import_argument(parser)
    return parser


def scenario_error_fix(exc: ScenarioError) -> str:
    """The fix line for a ScenarioError: a field to correct, or (for a file refused whole) the cause above."""
    if getattr(exc, "path", ""):
        return f"correct the field {exc.path} in the scenario file"
    if str(exc).startswith("no scenario ") and not str(exc).startswith("no scenario file"):
        return "choose one of the scenarios the message lists (--scenario NAME), or leave --scenario out to run all"
    return "do what the message above says: the file must be a plain UTF-8 YAML mapping of data"


def add_allow_import_argument(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--allow-import`` (accept ``model: "package.module:function"`` in the file) to ``parser``."""
    parser.add_argument(
        "--allow-import",
        action="store_true",
        help="let the file name model functions as 'package.module:function': the module is imported and the "
        "function called with the file's model_params, so this runs code the file names -- use it only for files "
        "you trust. The standard library, builtins, private modules and common libraries (sympy, yaml, numpy, "
        "pandas, ...) are refused even so. Default: registered models only",
    )
    return parser


def cli_run(args: argparse.Namespace | Sequence[str] | None = None) -> int:
    """``hierflat run FILE [--scenario NAME ...] [--out DIR] [--quiet]``.

    Runs the scenarios with :func:`run_file`, recording failures and going on.

    Parameters
    ----------
    args : argparse.Namespace or list of str
        Parsed arguments (from a parser set up by :func:`add_run_arguments`)
        or the command line after ``run``.

    Returns
    -------
    int
        0 when every scenario ran, 1 when some failed to build or run, 2 when
        the file is invalid.

    Examples
    --------
    >>> cli_run(["paper_quadrotor", "--scenario", "two_level", "--out", "results/paper"])  # doctest: +SKIP
    0
    """
    if args is None or not isinstance(args, argparse.Namespace):
        parser = add_run_arguments(
            argparse.ArgumentParser(prog="hierflat run", description="run the scenarios of a file")
        )
        args = parser.parse_args(None if args is None else list(args))
    out = args.out or str(Path("results") / Path(str(args.file)).name.removesuffix(".yaml").removesuffix(".yml"))
    stream = None if getattr(args, "quiet", False) else sys.stderr
    t0 = time.perf_counter()
    try:
        allow = bool(getattr(args, "allow_import", False))
        results = run_file(args.file, out, names=args.scenario, stream=stream, keep_going=True, allow_import=allow)
    except ScenarioError as exc:
        print(
            f"hierflat: error: {exc}\n  fix: {scenario_error_fix(exc)} (its fields are "
            f"described in the documentation of hierflat.scenario)",
            file=sys.stderr,
        )
        return 2
    n_all = len(dict.fromkeys(args.scenario)) if args.scenario else len(load_scenarios(args.file, allow_import=allow))
    failed = n_all - len(results)
    print(
        f"wrote {out}/report.md and {len(results)} figure(s) ({time.perf_counter() - t0:.1f} s)"
        + (f"; {failed} scenario(s) failed, see the report" if failed else "")
    )
    if failed:
        print(
            f"hierflat: error: {failed} of {n_all} scenario(s) failed to build or run\n"
            f"  fix: read the error of each in {out}/report.md (and <scenario>.json there)",
            file=sys.stderr,
        )
    return 1 if failed else 0

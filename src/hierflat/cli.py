"""Command-line interface.

* ``hierflat reproduce quadrotor [--quick] [--out DIR] [--readme README.md] [--executor ...] [--scheduler ...]``
  — the paper's study;
* ``hierflat run FILE.yaml [--scenario NAME ...] [--out DIR] [--allow-import]`` — run scenarios from a file;
* ``hierflat sweep FILE.yaml -g decay=1,3,10 -g noise_magnitude=0:1:11 [-o sweep.csv] [--scheduler tcp://..]``;
* ``hierflat plot sweep.csv [-o map.png]`` — stability map and error distribution of a sweep;

Also available as ``python -m hierflat``.

A mistake in the input or a problem of the environment (a missing or
unreadable file, a read-only output folder, a full disk, invalid YAML, a
scenario that fails, Ctrl-C) never ends in a traceback: the command prints ::

    hierflat: error: <what went wrong>
      fix: <how to fix it>

to stderr and exits non-zero (2: invalid input, 1: the environment or a run
failed, 130: interrupted).  An error that is a bug in hierflat prints a
one-line summary and asks for a report (exit 3); ``--debug`` (anywhere on the
command line) or ``HIERFLAT_DEBUG=1`` shows its traceback, and that of every
other error.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main", "EXIT_INPUT", "EXIT_FAILED", "EXIT_INTERNAL", "EXIT_INTERRUPTED"]

#: Exit codes of :func:`main` besides 0 (success).
EXIT_INPUT = 2
EXIT_FAILED = 1
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130


def _parser() -> argparse.ArgumentParser:
    from .scenario import add_allow_import_argument

    p = argparse.ArgumentParser(
        prog="hierflat",
        description="Hierarchical planning and control of flat systems via approximate simulation.",
    )
    p.add_argument(
        "--debug",
        action="store_true",
        help="show Python tracebacks of errors (also HIERFLAT_DEBUG=1); accepted anywhere on the command line",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    rep = sub.add_parser("reproduce", help="reproduce a study of the paper (writes figures and a report)")
    rep.add_argument("study", choices=["quadrotor"], help="which study")
    rep.add_argument("--out", default="results", help="output folder (default: results/)")
    rep.add_argument("--quick", action="store_true", help="reduced version (under a minute)")
    rep.add_argument("--quiet", action="store_true", help="no progress display")
    rep.add_argument(
        "--executor",
        default="batch",
        choices=["batch", "processes", "dask"],
        help="where the experiments' sweeps run: batch (default: this process, all cores), processes (worker "
        "processes), dask (a cluster; implied by --scheduler)",
    )
    rep.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="a Dask scheduler address")
    rep.add_argument(
        "--readme",
        metavar="README",
        help="afterwards, rewrite the headline block of this README (Fig. 4 and the table) from the run",
    )
    run = sub.add_parser("run", help="run the scenarios of a YAML file (writes <name>.png, <name>.json, report.md)")
    run.add_argument("file", help="scenario file (YAML), or the name of a shipped one (e.g. paper_quadrotor)")
    run.add_argument(
        "--scenario",
        "-s",
        action="extend",
        nargs="+",
        metavar="NAME",
        default=None,
        help="run only these scenarios (repeatable; default: all)",
    )
    run.add_argument("--out", default=None, help="output folder (default: results/<file name>)")
    run.add_argument("--quiet", action="store_true", help="no progress lines")
    add_allow_import_argument(run)
    from .sweeps import add_plot_arguments, add_sweep_arguments

    add_sweep_arguments(
        sub.add_parser("sweep", help="robustness sweep of a scenario: one CSV row per run, resumable, local or Dask")
    )
    add_plot_arguments(sub.add_parser("plot", help="stability map and error distribution of a sweep file"))
    from .export.command_line import add_export_arguments

    add_export_arguments(sub.add_parser("export", help="export a scenario's controller for an embedded target (C)"))
    return p


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "reproduce":
        from .studies.quadrotor import reproduce, update_readme

        if args.readme:  # before the study runs, not after
            from .studies.quadrotor import check_readme

            check_readme(args.readme)
        executor = "dask" if args.scheduler and args.executor == "batch" else args.executor
        command = "hierflat " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["reproduce"] else None
        summary = reproduce(
            args.out,
            quick=args.quick,
            stream=None if args.quiet else sys.stderr,
            executor=executor,
            scheduler=args.scheduler,
            command=command,
        )
        print(f"wrote {args.out}/report.md, report.html, summary.json and figures ({summary['seconds']:.1f} s)")
        if args.readme:
            readme = Path(args.readme)
            update_readme(summary, args.out, readme, figure_dir=readme.parent / "docs" / "figures")
            print(f"updated the headline block of {readme}")
        return 0
    if args.command == "run":
        from .scenario import cli_run

        return cli_run(args)
    if args.command == "sweep":
        from .sweeps import cli_sweep

        return cli_sweep(args)
    if args.command == "plot":
        from .sweeps import cli_plot

        return cli_plot(args)
    if args.command == "export":
        from .export.command_line import cli_export

        return cli_export(args)
    return EXIT_INPUT  # pragma: no cover - argparse enforces the choices


# =========================================================================== errors -> cause and fix
def _os_error(exc: OSError) -> tuple[str, str, int]:
    name = exc.filename if exc.filename is not None else ""
    where = f" {name}" if name else ""
    why = exc.strerror or str(exc)
    if isinstance(exc, PermissionError):
        return (
            f"permission denied:{where} ({why})",
            "choose a file or folder you may write to (--out / -o), or change its permissions",
            EXIT_FAILED,
        )
    if isinstance(exc, FileNotFoundError):
        return f"no such file or folder:{where}", "check the path (and the current folder)", EXIT_INPUT
    if isinstance(exc, IsADirectoryError):
        return f"{name or 'the path'} is a folder, not a file", "name a file", EXIT_INPUT
    if isinstance(exc, NotADirectoryError):
        return f"a part of{where} is a file, not a folder", "check the path", EXIT_INPUT
    if isinstance(exc, FileExistsError):
        return f"{name or 'the path'} already exists", "remove it or choose another name", EXIT_INPUT
    if exc.errno == errno.ENOSPC:
        return f"no space left on the device{' writing ' + str(name) if name else ''}", "free disk space", EXIT_FAILED
    if exc.errno == errno.EROFS:
        return f"read-only file system:{where}", "write the outputs to a writable folder (--out / -o)", EXIT_FAILED
    return (
        f"{type(exc).__name__}:{where} {why}",
        "check the path, its permissions and free disk space",
        EXIT_FAILED,
    )


def _explain(exc: BaseException) -> tuple[str, str, int] | None:
    """(cause, fix, exit code) for a user's mistake or an environment problem; None for a bug in hierflat."""
    from .errors import ModelError, NotLinearizableError, SingularityError
    from .scenario import ScenarioError

    try:
        import yaml

        yaml_error: type | tuple = yaml.YAMLError
    except ImportError:  # pragma: no cover - PyYAML is a dependency
        yaml_error = ()
    text = str(exc) or type(exc).__name__
    if isinstance(exc, ScenarioError):
        from .scenario import scenario_error_fix

        return text, f"{scenario_error_fix(exc)} (see `hierflat run --help`)", EXIT_INPUT
    if isinstance(exc, UnicodeError):
        return (
            f"a file is not UTF-8 text ({text})",
            "name a text file (YAML or CSV) saved as UTF-8, not a binary file",
            EXIT_INPUT,
        )
    if yaml_error and isinstance(exc, yaml_error):
        return f"not valid YAML: {text}", "fix the syntax at the line shown", EXIT_INPUT
    from .sweeps import SweepSchedulerError

    if isinstance(exc, SweepSchedulerError):  # (a ConnectionError, but not about a file)
        return (
            text,
            "start the scheduler and its workers (`dask scheduler`, then `dask worker ADDRESS`), check the address "
            "and port, or drop --scheduler to run on this machine",
            EXIT_FAILED,
        )
    if isinstance(exc, OSError):
        return _os_error(exc)
    if isinstance(exc, RecursionError):
        return (
            "the input is nested too deeply to be read",
            "simplify the file: a scenario needs only a few levels of nesting",
            EXIT_INPUT,
        )
    if isinstance(exc, MemoryError):
        return (
            "ran out of memory",
            "reduce the output grid (t_eval), the number of runs (--samples, --grid) or the noise rate",
            EXIT_FAILED,
        )
    if isinstance(exc, (ModelError, NotLinearizableError)):
        return text, "correct the model (its equations, names or parameters) as the message says", EXIT_INPUT
    if isinstance(exc, SingularityError):
        return text, "move the start state or the plan off the singular set named above", EXIT_FAILED
    if isinstance(exc, ImportError):
        missing = getattr(exc, "name", None)
        fix = f"install it: pip install {missing}" if missing else "install the missing package"
        return f"a package is missing: {text}", fix, EXIT_FAILED
    if isinstance(exc, (ValueError, ArithmeticError, LookupError)):
        return text, "correct the input named in the message", EXIT_INPUT
    if isinstance(exc, RuntimeError):  # the engine, the LMI solver, numba, a process pool
        return (
            text,
            "see the message; if its cause is not in your input, rerun with --debug and report the traceback",
            EXIT_FAILED,
        )
    return None


def _debug_requested(argv: list[str]) -> bool:
    return "--debug" in argv or os.environ.get("HIERFLAT_DEBUG", "").strip().lower() not in ("", "0", "false", "no")


def _print_error(cause: str, fix: str) -> None:
    print(f"hierflat: error: {cause}\n  fix: {fix}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hierflat`` console script.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success; 2 for invalid input, 1 when the environment or a run
        failed, 3 for an internal error, 130 when interrupted (see the module
        docs).  Errors print their cause and fix to stderr, never a traceback
        unless ``--debug`` or ``HIERFLAT_DEBUG=1`` is given.
    """
    args_list = list(sys.argv[1:] if argv is None else argv)
    debug = _debug_requested(args_list)
    args_list = [a for a in args_list if a != "--debug"]
    try:
        args = _parser().parse_args(args_list)
        return _dispatch(args)
    except KeyboardInterrupt as exc:
        if debug:
            raise
        notes = "".join(f"\n  {n}" for n in getattr(exc, "__notes__", ()))
        print(f"hierflat: interrupted{notes}", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
    except SystemExit:
        raise
    except BrokenPipeError:  # output piped into a command that stopped reading (| head)
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):  # pragma: no cover - stdout without a file descriptor
            pass
        return EXIT_FAILED
    except Exception as exc:
        if debug:
            raise
        explained = _explain(exc)
        if explained is not None:
            cause, fix, code = explained
            _print_error(cause, fix)
            return code
        tb = exc.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        at = f" at {Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno}" if tb is not None else ""
        print(
            f"hierflat: internal error: {type(exc).__name__}: {exc}{at}\n"
            f"  this is a bug in hierflat, not in your input: rerun with --debug (or HIERFLAT_DEBUG=1) to see the "
            f"traceback, and report it to the hierflat maintainers with the command line and that output",
            file=sys.stderr,
            flush=True,
        )
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

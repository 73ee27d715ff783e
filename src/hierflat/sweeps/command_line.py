"""The command line: ``hierflat sweep`` and ``hierflat plot``, and the ``--grid`` syntax."""

from __future__ import annotations

import argparse
import errno
import json
import os
import stat
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .errors import SweepInfrastructureError, SweepInterrupted, SweepLockedError, SweepSchedulerError
from .grid import MAX_RUNS, _is_num
from .plot import plot_sweep
from .runner import DEFAULT_RETRIES, sweep


def _parse_value(text: str):
    t = text.strip()
    if t.lower() in ("none", "null"):
        return None
    try:
        return json.loads(t)
    except ValueError:
        return t


def parse_grid(items: Sequence[str], *, max_runs: int | None = MAX_RUNS) -> dict[str, list]:
    """``["decay=1,3,5", "noise_magnitude=0:0.7:8", "K=synthesize"]`` -> a grid mapping.

    ``KEY=V1,V2,...`` lists values (numbers, words, or JSON such as
    ``[[...]]``); ``KEY=LO:HI:N`` gives N evenly spaced numbers; ``KEY=[...]``
    is a JSON list.  An ``N`` above ``max_runs`` (default :data:`MAX_RUNS`;
    None: no limit) is refused before a value is made.

    Raises
    ------
    ValueError
        A malformed item, or a range of more than ``max_runs`` values.

    Examples
    --------
    >>> parse_grid(["decay=1,3", "noise_magnitude=0:0.2:3", "noise_kind=uniform"])
    {'decay': [1, 3], 'noise_magnitude': [0.0, 0.1, 0.2], 'noise_kind': ['uniform']}
    """
    grid: dict[str, list] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--grid {item!r}: expected KEY=V1,V2,... (e.g. decay=1,3,5 or noise_magnitude=0:0.7:8)")
        key, text = item.split("=", 1)
        key, text = key.strip(), text.strip()
        if not key or not text:
            raise ValueError(f"--grid {item!r}: expected KEY=V1,V2,... with a name and at least one value")
        parts = text.split(":")
        if len(parts) == 3 and all(_is_num(_parse_value(q)) for q in parts):
            lo, hi, num = (_parse_value(q) for q in parts)
            if not (isinstance(num, int) and not isinstance(num, bool) and num >= 1):
                raise ValueError(f"--grid {item!r}: LO:HI:N needs an integer N >= 1")
            if max_runs is not None and num > max_runs:
                raise ValueError(
                    f"--grid {item!r}: N = {num:,} values, more than the {max_runs:,} runs a sweep may have "
                    f"(--max-runs); give a smaller N, or split the range into {-(-num // max_runs)} sweeps over "
                    f"consecutive parts of [{lo}, {hi}], each with N <= {max_runs:,} (they may append to the same "
                    f"file in turn)"
                )
            vals = [float(v) for v in np.linspace(lo, hi, num)]
        elif text.startswith("["):
            vals = _parse_value(text)
            if not isinstance(vals, list):
                raise ValueError(f"--grid {item!r}: not a JSON list")
        else:
            vals = [_parse_value(v) for v in _split_top(text)]
        grid.setdefault(key, []).extend(vals)
    return grid


def _split_top(text: str) -> list[str]:
    """Split on commas outside brackets and braces."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [s for s in out if s.strip()]


def _read_grid_file(path) -> Mapping:
    """The mapping of a ``--grid-file``; an unreadable or malformed file is a ``ValueError`` naming it."""
    import yaml

    try:
        _check_regular_input(Path(path), "grid file")
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"cannot read the grid file {path} (--grid-file): not UTF-8 text ({exc.reason}); "
                         f"give a YAML or JSON mapping parameter -> list of values") from None  # fmt: skip
    except OSError as exc:
        raise ValueError(f"cannot read the grid file {path} (--grid-file): {exc.strerror or exc}; check that "
                         f"path (a YAML or JSON mapping parameter -> list of values)") from None  # fmt: skip
    try:
        extra = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"the grid file {path} (--grid-file) is not valid YAML ({exc}); fix the grid file") from None
    if not isinstance(extra, Mapping):
        raise ValueError(f"the grid file {path} (--grid-file): expected a mapping parameter -> list of values, "
                         f"got {type(extra).__name__}")  # fmt: skip
    return extra


def _check_regular_input(path: Path, what: str) -> None:
    """A file to read must be a regular file: a device such as /dev/zero would be read forever."""
    try:
        st = os.stat(path)
    except OSError:
        return  # reading it raises the real cause
    if not stat.S_ISREG(st.st_mode):
        raise OSError(errno.EINVAL, f"not a regular file (a folder, device or FIFO): give the {what}", str(path))


def _oserror_message(exc: OSError, out) -> str:
    """The CLI's text of an ``OSError``: the sweep-file hint only for errors about the sweep file itself."""
    where = f" ({exc.filename})" if exc.filename else ""
    text = f"{exc.strerror or exc}{where}"
    if exc.filename is not None and out is not None:
        try:
            target = Path(os.path.abspath(os.fsdecode(exc.filename)))
            outp = Path(os.path.abspath(os.fspath(out)))
        except (TypeError, ValueError):  # pragma: no cover - a filename that is no path
            target = outp = None
        if target is not None and (target == outp or target in outp.parents
                                   or target.parent == outp.parent and target.name.startswith(outp.name)):  # fmt: skip
            return f"cannot write the sweep file {out}: {text}; check the path and its permissions (-o names " \
                   f"the sweep file)"  # fmt: skip
    return f"{text} (not the sweep file {out}, which was left unchanged); fix that cause and run the same command again"


def _controller_from_ref(ref: str | None, allow_import: bool):
    """The factory ``--controller package.module:function`` names (None for None), behind ``--allow-import``.

    As for ``model: "package.module:function"`` in a scenario file, nothing is imported without the opt-in,
    and even with it never the standard library, builtins, common libraries, private names or hierflat.
    """
    import importlib
    import inspect

    from ..scenario.model_refs import LIBRARIES_REFUSED, MODEL_REF_RE

    if ref is None:
        return None
    if not MODEL_REF_RE.match(ref):
        raise ValueError(f"--controller {ref!r}: expected PACKAGE.MODULE:FUNCTION, e.g. mycontrollers:pid")
    mod_name, fn_name = ref.split(":")
    if not allow_import:
        raise ValueError(
            f"--controller {ref} imports and calls code of yours, which hierflat does only with the opt-in: add "
            f"--allow-import (the same opt-in as model: 'package.module:function' in a scenario file)"
        )
    top = mod_name.split(".")[0]
    if top == "builtins" or top in sys.builtin_module_names or top in sys.stdlib_module_names:
        raise ValueError(f"--controller {ref}: refusing a module of Python's standard library; name a function "
                         f"of your own module that returns a controller")  # fmt: skip
    if top in LIBRARIES_REFUSED or top == "hierflat":
        raise ValueError(f"--controller {ref}: refusing a function of the library {top!r}; name a function of "
                         f"your own module that returns a controller")  # fmt: skip
    private = [p for p in (*mod_name.split("."), fn_name) if p.startswith("_")]
    if private:
        raise ValueError(f"--controller {ref}: {private[0]!r} is private (starts with '_'); name a public function")
    try:
        module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise ValueError(f"--controller {ref}: cannot import module {mod_name!r} ({type(exc).__name__}: {exc}); put "
                         f"the folder that holds it on PYTHONPATH or install it") from None  # fmt: skip
    fn = getattr(module, fn_name, None)
    if not (inspect.isfunction(fn) or inspect.isclass(fn)):
        what = "nothing" if fn is None else f"a {type(fn).__name__}"
        raise ValueError(f"--controller {ref}: module {mod_name!r} has {what} named {fn_name!r}; name a function "
                         f"(or class) that is called with each design's BuiltScenario and returns a "
                         f"controller")  # fmt: skip
    return fn


def add_sweep_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the arguments of ``hierflat sweep`` to ``parser`` (see :func:`cli_sweep`)."""
    parser.add_argument("file", help="scenario file (YAML), or the name of a shipped one (e.g. paper_quadrotor)")
    parser.add_argument("--scenario", "-s", default=None, metavar="NAME",
                        help="the scenario to vary (needed when the file holds several)")  # fmt: skip
    from .grid import grid_keys

    parser.add_argument("--grid", "-g", action="append", default=[], metavar="KEY=VALUES",
                        help="a swept parameter: KEY=V1,V2,... or KEY=LO:HI:N (repeatable), e.g. "
                             "--grid decay=1,3,5 --grid noise_kind=uniform --grid noise_magnitude=0:0.7:8. "
                             f"KEY is one of: {', '.join(grid_keys())}")  # fmt: skip
    parser.add_argument("--grid-file", default=None, metavar="GRID.yaml",
                        help="a YAML/JSON mapping parameter -> list of values (merged with --grid)")  # fmt: skip
    parser.add_argument("--samples", type=int, default=None, metavar="N",
                        help="draw N random runs from the grid instead of the full product")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="seed of --samples (default 0)")
    parser.add_argument("--out", "-o", default="sweep.csv", help="the sweep file (CSV; default sweep.csv)")
    parser.add_argument("--executor", choices=["auto", "batch", "processes", "dask"], default="auto",
                        help="where runs execute (default auto: batch here, processes for large sweeps, "
                             "dask with --scheduler)")  # fmt: skip
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="a Dask scheduler address")
    parser.add_argument("--workers", type=int, default=None, help="worker processes for --executor processes")
    parser.add_argument("--chunk-size", type=int, default=None, help="runs per batch task")
    parser.add_argument("--retries", type=int, default=DEFAULT_RETRIES, metavar="N",
                        help="extra attempts of runs that failed for a reason outside them: a dead worker, a "
                             f"permission or disk error, ... (default {DEFAULT_RETRIES}); never written as "
                             "rows")  # fmt: skip
    parser.add_argument("--repair", action="store_true",
                        help="rewrite an output file with malformed rows without them (atomically) and run "
                             "them again, instead of refusing it")  # fmt: skip
    parser.add_argument("--max-runs", type=int, default=MAX_RUNS, metavar="N",
                        help=f"refuse a sweep of more than N runs before building it (default {MAX_RUNS:,}); "
                             "split a larger one into several sweeps")  # fmt: skip
    parser.add_argument("--controller", default=None, metavar="PACKAGE.MODULE:FUNCTION",
                        help="run a controller of your own instead of the scenario's hierarchy: the function (or "
                             "class) is called with each design's BuiltScenario and returns the controller; it "
                             "imports and calls that code, so it needs --allow-import (the module must be "
                             "importable: on PYTHONPATH or installed)")  # fmt: skip
    from ..scenario import add_allow_import_argument

    add_allow_import_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    return parser


def cli_sweep(args: argparse.Namespace | Sequence[str] | None = None) -> int:
    """``hierflat sweep FILE [--scenario NAME] --grid KEY=VALUES ... [--samples N] [--out sweep.csv]
    [--executor ...] [--scheduler tcp://...] [--retries N] [--repair] [--allow-import]
    [--controller package.module:function]``.

    ``--controller`` runs a controller of your own (see :func:`~hierflat.sweeps.sweep`'s ``controller=``);
    it imports and calls the code it names, so it needs ``--allow-import``, the opt-in a scenario file's
    ``model: "package.module:function"`` needs, with the same refusals (the standard library, builtins,
    common libraries, private names; here also hierflat itself).

    Returns 0 when the sweep completed (failed runs are rows, not errors);
    2 for a bad grid, scenario or output file (the file is left unchanged);
    1 when another sweep holds the file, or runs kept failing for a reason
    outside them (a dead worker, a permission or disk error) — the rows that
    finished are kept; 130 after Ctrl-C, with the rows that finished kept.
    Each error prints its cause and how to go on, never a traceback.

    Examples
    --------
    >>> cli_sweep(["paper_quadrotor", "-s", "two_level", "--grid", "decay=1,3,5", "--out", "s.csv"])  # doctest: +SKIP
    0
    """
    if args is None or not isinstance(args, argparse.Namespace):
        parser = add_sweep_arguments(argparse.ArgumentParser(prog="hierflat sweep", description="robustness sweep"))
        args = parser.parse_args(None if args is None else list(args))
    from ..scenario import ScenarioError

    def fail(msg: str, code: int) -> int:
        print(f"hierflat sweep: error: {msg}", file=sys.stderr, flush=True)
        return code

    try:
        import yaml

        yaml_error: type | tuple = yaml.YAMLError
    except ImportError:  # pragma: no cover - PyYAML is a dependency
        yaml_error = ()
    max_runs = getattr(args, "max_runs", MAX_RUNS)
    try:
        grid = parse_grid(args.grid, max_runs=max_runs)
        if args.grid_file:
            for k, v in _read_grid_file(args.grid_file).items():
                grid.setdefault(k, []).extend(v if isinstance(v, list) else [v])
        allow_import = getattr(args, "allow_import", False)
        controller = _controller_from_ref(getattr(args, "controller", None), allow_import)
        res = sweep(args.file, grid or None, args.samples, out=args.out, scenario=args.scenario,
                    executor=args.executor, scheduler=args.scheduler, workers=args.workers,
                    progress=not args.quiet, seed=args.seed, chunk_size=args.chunk_size,
                    retries=getattr(args, "retries", DEFAULT_RETRIES), repair=getattr(args, "repair", False),
                    allow_import=allow_import, max_runs=max_runs, controller=controller)  # fmt: skip
    except KeyboardInterrupt as exc:
        msg = str(exc) if isinstance(exc, SweepInterrupted) else "sweep interrupted; run the same command to resume"
        print(f"hierflat sweep: {msg}", file=sys.stderr, flush=True)
        return 130
    except (SweepLockedError, SweepInfrastructureError, SweepSchedulerError) as exc:  # before OSError: the last is one
        return fail(str(exc), 1)
    except (ValueError, TypeError, ScenarioError) as exc:  # SweepFileError included: the file is unchanged
        return fail(str(exc), 2)
    except yaml_error as exc:
        return fail(f"the grid file {args.grid_file} is not valid YAML ({exc}); fix the grid file", 2)
    except OSError as exc:
        return fail(_oserror_message(exc, args.out), 1 if isinstance(exc, PermissionError) else 2)
    print(res)
    return 0


def add_plot_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the arguments of ``hierflat plot`` to ``parser`` (see :func:`cli_plot`)."""
    parser.add_argument("file", help="a sweep file (CSV) written by hierflat sweep")
    parser.add_argument("--out", "-o", default=None, help="the figure (PNG; default: FILE with .png)")
    parser.add_argument("--x", default="decay", help="column on the map's x axis (default decay)")
    parser.add_argument("--y", default="noise_magnitude", help="column on the map's y axis (default noise_magnitude)")
    parser.add_argument("--color", default="max_error", help="column coloured on the map (default max_error)")
    return parser


def cli_plot(args: argparse.Namespace | Sequence[str] | None = None) -> int:
    """``hierflat plot sweep.csv [--out sweep.png] [--x decay] [--y noise_magnitude] [--color max_error]``.

    Returns 0 on success, 2 when the file cannot be plotted.

    Examples
    --------
    >>> cli_plot(["sweep.csv", "--out", "sweep.png"])     # doctest: +SKIP
    0
    """
    if args is None or not isinstance(args, argparse.Namespace):
        parser = add_plot_arguments(argparse.ArgumentParser(prog="hierflat plot", description="plot a sweep file"))
        args = parser.parse_args(None if args is None else list(args))
    out = args.out or str(Path(args.file).with_suffix(".png"))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig = plot_sweep(args.file, out, x=args.x, y=args.y, color=args.color)
        plt.close(fig)
    except OSError as exc:
        where = exc.filename or args.file
        if str(where) == str(out):
            fix = f"write the figure into a folder that exists and that you can write (-o/--out; now {out})"
        else:
            fix = f"check that the sweep file {args.file} exists and is readable"
        print(f"hierflat plot: error: cannot use {where}: {exc.strerror or exc}\n  fix: {fix}", file=sys.stderr)
        return 2
    except (ValueError, KeyError) as exc:
        print(
            f"hierflat plot: error: {exc}\n  fix: plot a file written by 'hierflat sweep' (--x/--y/--color name "
            f"its columns)",
            file=sys.stderr,
        )
        return 2
    print(f"wrote {out}")
    return 0

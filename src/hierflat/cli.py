"""Command-line interface.

* ``hierflat reproduce quadrotor [--quick] [--out DIR] [--readme README.md]`` — the paper's study;
* ``hierflat run FILE.yaml [--scenario NAME ...] [--out DIR]`` — run scenarios from a file;
* ``hierflat sweep FILE.yaml -g decay=1,3,10 -g noise_magnitude=0:1:11 [-o sweep.csv] [--scheduler tcp://..]``;
* ``hierflat plot sweep.csv [-o map.png]`` — stability map and error distribution of a sweep;

Also available as ``python -m hierflat``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hierflat",
        description="Hierarchical planning and control of flat systems via approximate simulation.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    rep = sub.add_parser("reproduce", help="reproduce a study of the paper (writes figures and a report)")
    rep.add_argument("study", choices=["quadrotor"], help="which study")
    rep.add_argument("--out", default="results", help="output folder (default: results/)")
    rep.add_argument("--quick", action="store_true", help="reduced version (under a minute)")
    rep.add_argument("--quiet", action="store_true", help="no progress display")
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
    from .sweeps import add_plot_arguments, add_sweep_arguments

    add_sweep_arguments(
        sub.add_parser("sweep", help="robustness sweep of a scenario: one CSV row per run, resumable, local or Dask")
    )
    add_plot_arguments(sub.add_parser("plot", help="stability map and error distribution of a sweep file"))
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hierflat`` console script."""
    args = _parser().parse_args(argv)
    if args.command == "reproduce":
        from .studies.quadrotor import reproduce, update_readme

        summary = reproduce(args.out, quick=args.quick, stream=None if args.quiet else sys.stderr)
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
    return 2  # pragma: no cover - argparse enforces the choices


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

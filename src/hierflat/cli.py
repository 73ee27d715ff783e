"""Command-line interface: ``hierflat reproduce quadrotor``.

Also available as ``python -m hierflat``.
"""

from __future__ import annotations

import argparse
import sys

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
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hierflat`` console script."""
    args = _parser().parse_args(argv)
    if args.command == "reproduce":
        from .studies.quadrotor import reproduce

        res = reproduce(args.out, quick=args.quick, stream=None if args.quiet else sys.stderr)
        print(f"wrote {args.out}/report.md, report.html, summary.json ({res.seconds:.1f} s)")
        return 0
    return 2  # pragma: no cover - argparse enforces the choices


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""Where a study's numbers come from: versions, commit, date, machine, solver settings."""

from __future__ import annotations

import datetime as _dt
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

__all__ = ["provenance"]

#: The libraries whose versions change a study's numbers.
_LIBRARIES = ("numpy", "scipy", "sympy", "cvxpy", "clarabel", "numba", "control", "matplotlib")


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _git_commit(where: Path) -> str:
    """The commit of the checkout holding ``where`` (with ``+changes`` when files differ from it), or why not."""
    try:
        head = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return head + ("+changes" if dirty else "")


def provenance(command: str, **settings) -> dict:
    """What produced a study: the command, hierflat's version and commit, the date, Python and library versions.

    Parameters
    ----------
    command : str
        The command line (or call) that ran the study.
    **settings
        Further entries to record (solver tolerances, quick or full, ...).

    Returns
    -------
    dict
        Plain values (strings and numbers), ready for ``summary.json``.
    """
    here = Path(__file__).resolve().parent
    return {
        "command": command,
        "hierflat": _version("hierflat"),
        "commit": _git_commit(here),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "libraries": {name: _version(name) for name in _LIBRARIES},
        **settings,
    }

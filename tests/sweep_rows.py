"""Helpers shared by the sweep tests (imported by name: conftest puts this folder on sys.path)."""

import csv


def rows_of(path, drop=("wall_time",)):
    """The rows of a sweep file as a dict run_key -> row (without the columns in drop); keys must be unique."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    keys = [r["run_key"] for r in rows]
    assert len(keys) == len(set(keys)), "a run key appears twice"
    return {r["run_key"]: {k: v for k, v in r.items() if k not in drop} for r in rows}

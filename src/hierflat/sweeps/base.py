"""The base scenario of a sweep: resolving what the caller gave, and its fingerprint (part of every run key)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path


def _resolve_base(base, scenario: str | None, allow_import: bool = False):
    from ..scenario import BuiltScenario, Scenario, load_scenarios

    if isinstance(base, BuiltScenario):
        base = base.scenario
    if isinstance(base, Scenario):
        if scenario is not None and scenario != base.name:
            raise ValueError(f"scenario={scenario!r} was given with a Scenario named {base.name!r}; drop scenario=")
        return base
    if isinstance(base, (str, Path)) or hasattr(base, "__fspath__"):
        scen = load_scenarios(base, allow_import=True) if allow_import else load_scenarios(base)
        if scenario is None:
            if len(scen) != 1:
                raise ValueError(
                    f"{base} holds {len(scen)} scenarios ({', '.join(scen)}); say which to sweep with "
                    f"scenario='name' (--scenario NAME on the command line)"
                )
            return next(iter(scen.values()))
        if scenario not in scen:
            raise ValueError(f"no scenario {scenario!r} in {base}; scenarios: {', '.join(scen)}")
        return scen[scenario]
    raise TypeError(
        f"base must be a Scenario, a BuiltScenario, or a scenario file path/shipped name (with scenario=...), "
        f"got {type(base).__name__}"
    )


def _base_fingerprint(base, controller: str | None = None) -> str:
    """A hash of the base scenario (and of the qualified name of a sweep's ``controller=`` factory, if any)."""
    data = {"name": base.name, "scenario": base.to_dict()}
    if controller is not None:  # rows of the hierarchies keep their keys; a user's controller has its own
        data["controller"] = controller
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]

"""Loading scenario files: shipped files, ``defaults`` merged into each scenario, every scenario validated."""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import ScenarioError, _At, _Source, _suggest
from .fields import _FIELDS
from .schema import Scenario, _validate
from .values import _check_keys, _mapping, _string
from .yaml_reader import MAX_DEPTH, _paths, _read_text, _yaml_with_lines


def _merge(base, over):
    """Deep merge of mappings; a mapping whose ``kind`` changes is replaced, not merged."""
    if isinstance(base, Mapping) and isinstance(over, Mapping):
        if "kind" in base and "kind" in over and base["kind"] != over["kind"]:
            return dict(over)
        out = dict(base)
        for k, v in over.items():
            out[k] = _merge(base[k], v) if k in base else v
        return out
    return over


def _shipped_dir():
    return resources.files("hierflat") / "scenarios"


def shipped_scenarios() -> list[str]:
    """Names of the scenario files shipped with hierflat (usable as ``load_scenarios(name)``).

    Examples
    --------
    >>> "paper_quadrotor" in shipped_scenarios()
    True
    """
    d = _shipped_dir()
    if not d.is_dir():  # pragma: no cover - the folder is package data
        return []
    return sorted(p.name[: -len(".yaml")] for p in d.iterdir() if p.name.endswith(".yaml"))


def _read_source(source) -> tuple[Any, _Source, str]:
    if isinstance(source, Mapping):
        try:
            paths = _paths(source)
        except RecursionError:
            raise ScenarioError(
                f"the scenario data is nested more than {MAX_DEPTH} levels deep (or refers to itself)"
            ) from None
        return source, _Source("<dict>", paths), "<dict>"
    if not isinstance(source, (str, Path)) and not hasattr(source, "__fspath__"):
        raise ScenarioError(
            f"source must be a path to a YAML file, the name of a shipped scenario file "
            f"({', '.join(shipped_scenarios())}) or a dict, got {type(source).__name__}"
        )
    p = Path(source)
    if p.is_dir():
        raise ScenarioError(f"{str(source)!r} is a folder; name a scenario file (YAML) in it")
    if p.is_file():
        text = _read_text(p, str(p))
        return (*_yaml_with_lines(text, p.name), str(p))
    shipped = shipped_scenarios()
    stem = str(source).removesuffix(".yaml")
    if isinstance(source, str) and stem in shipped:
        res = _shipped_dir() / f"{stem}.yaml"
        return (*_yaml_with_lines(res.read_text(encoding="utf-8"), f"{stem}.yaml"), f"{stem}.yaml")
    raise ScenarioError(
        f"no scenario file {str(source)!r}: it is neither a file nor a shipped scenario file; "
        f"{_suggest(stem, shipped)}shipped: {', '.join(shipped) or 'none'}"
    )


def load_scenarios(source: str | Path | Mapping[str, Any], *, allow_import: bool = False) -> dict[str, Scenario]:
    """Load and validate every scenario of a file (``defaults`` merged into each).

    Parameters
    ----------
    source : path, str or dict
        A YAML file, the name of a shipped file (see :func:`shipped_scenarios`),
        or the parsed content as a dict with ``scenarios`` (and optionally
        ``defaults`` and ``description``).
    allow_import : bool
        Accept ``model: "package.module:function"``: hierflat then imports
        that module and calls the function with ``model_params`` when the
        scenario is built.  Off by default, since a scenario file is data: with
        it off only registered models can be named (see
        :func:`hierflat.models.register_model`).  Turn it on only for files you
        trust; even then the standard library, builtins, private modules and
        hierflat's own non-model modules are refused before anything is imported.

    Returns
    -------
    dict of str to Scenario
        In the file's order.

    Raises
    ------
    ScenarioError
        Naming the field, the expected form and, for files, the line.

    Examples
    --------
    >>> scen = load_scenarios("paper_quadrotor")
    >>> scen["three_level"].tracking_gains
    (40.0, 70.0, 50.0, 12.0)
    >>> load_scenarios({"scenarios": {"a": {"model": "pvtol", "architecture": "two-level", "decay": "three",
    ...     "x0": [0], "t_span": [0, 1], "plan": {"kind": "straight_line", "z0": [0], "zf": [1]}}}})
    Traceback (most recent call last):
    ...
    hierflat.scenario.ScenarioError: scenarios.a.decay: expected a positive number (λ of eq. 3), got 'three'
    """
    data, src, label = _read_source(source)
    root = _At((), src)
    top = _mapping(root, data, "a mapping with 'scenarios' (and optionally 'defaults', 'description')")
    _check_keys(root, top, ("description", "defaults", "scenarios"), what="top-level key")
    if top.get("description") is not None:
        _string(root / "description", top["description"])
    defaults = top.get("defaults") or {}
    _mapping(root / "defaults", defaults, "a mapping of scenario fields merged into every scenario")
    _check_keys(root / "defaults", defaults, _FIELDS)
    scen = top.get("scenarios")
    if not scen:
        raise (root / "scenarios").error("missing or empty; expected a mapping of scenario names to scenarios")
    _mapping(root / "scenarios", scen, "a mapping of scenario names to scenarios")
    out: dict[str, Scenario] = {}
    for name, raw in scen.items():
        at = _At(("scenarios", name), src, ("scenarios", name))
        if raw is None:
            raw = {}
        _mapping(at, raw, "a mapping of scenario fields")
        merged = _merge(defaults, raw)
        inherited = frozenset(k for k in defaults if k not in raw)
        out[name] = _validate(name, merged, at, inherited, label, allow_import=bool(allow_import))
    return out

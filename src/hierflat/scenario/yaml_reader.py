"""Bounded, line-tracking YAML reading for scenario and grid files.

At most :data:`MAX_FILE_BYTES` of UTF-8 text, nested at most :data:`MAX_DEPTH` levels, no anchors, aliases,
tags or duplicate keys, YAML 1.2 floats; the line of every field path is kept for error messages.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .errors import ScenarioError, _dotted, _Source

#: Largest scenario file read (bytes) and deepest nesting of its mappings and lists.
MAX_FILE_BYTES = 1 << 20
MAX_DEPTH = 32


def _yaml_loader_class(name: str = "<text>"):
    """A SafeLoader that reads 1e3 as a float (YAML 1.2), refuses anchors and aliases and bounds the nesting.

    Built per call (no global state).  Refusing ``&anchor`` / ``*alias`` at composition, before anything is
    expanded, is what makes a "billion laughs" file fail in microseconds instead of taking gigabytes.
    """
    import yaml

    class Loader(yaml.SafeLoader):
        _depth = 0

        def compose_node(self, parent, index):
            event = self.peek_event()
            line = event.start_mark.line + 1 if event.start_mark is not None else "?"
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
                sign = "*" if isinstance(event, yaml.AliasEvent) else "&"
                raise ScenarioError(
                    f"{name}, line {line}: YAML anchors and aliases ({sign}{event.anchor}) are not accepted in "
                    f"scenario and grid files (a few hundred bytes of nested aliases expand into gigabytes); write the "
                    f"values out, or put settings shared by several scenarios under defaults:"
                )
            self._depth += 1
            try:
                if self._depth > MAX_DEPTH:
                    raise ScenarioError(
                        f"{name}, line {line}: nested more than {MAX_DEPTH} levels deep; a scenario needs a few "
                        f"levels (scenarios: name: field: value), so the file is not a scenario file"
                    )
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1

    Loader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
        list("-+0123456789"),
    )
    return Loader


def _parse_yaml(text: str, name: str) -> tuple[Any, dict[tuple, int]]:
    try:
        import yaml
    except ImportError as exc:  # pragma: no cover - PyYAML is a dependency
        raise ScenarioError("reading scenario files needs PyYAML: pip install pyyaml") from exc
    loader = _yaml_loader_class(name)(text)
    lines: dict[tuple, int] = {}

    plain_tags = ("tag:yaml.org,2002:map", "tag:yaml.org,2002:seq")

    def walk(node, path):
        if isinstance(node, (yaml.MappingNode, yaml.SequenceNode)) and node.tag not in plain_tags:
            raise ScenarioError(
                f"{name}, line {node.start_mark.line + 1}: the YAML tag {node.tag!r} is not accepted in scenario "
                f"files (they hold plain mappings, lists and values); remove the tag"
            )
        if isinstance(node, yaml.MappingNode):
            loader.flatten_mapping(node)
            out = {}
            for knode, vnode in node.value:
                if not isinstance(knode, yaml.ScalarNode):
                    raise ScenarioError(f"{name}, line {knode.start_mark.line + 1}: mapping keys must be plain names")
                key = str(knode.value)
                p = path + (key,)
                if key in out:
                    raise ScenarioError(
                        f"{_dotted(p)}: duplicate key ({name}, lines {lines[p]} and {knode.start_mark.line + 1}); "
                        f"give each field once",
                        path=_dotted(p),
                    )
                lines[p] = knode.start_mark.line + 1
                out[key] = walk(vnode, p)
            return out
        if isinstance(node, yaml.SequenceNode):
            out = []
            for i, item in enumerate(node.value):
                lines[path + (i,)] = item.start_mark.line + 1
                out.append(walk(item, path + (i,)))
            return out
        return loader.construct_object(node, deep=True)

    try:
        node = loader.get_single_node()
        data = None if node is None else walk(node, ())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{name}: not valid YAML: {exc}; fix the syntax at the line shown") from exc
    except RecursionError:  # pragma: no cover - MAX_DEPTH keeps composition far below the limit
        raise ScenarioError(f"{name}: nested too deeply to be a scenario file") from None
    finally:
        loader.dispose()
    lines[()] = 1
    return data, lines


def _paths(data, path=()) -> dict[tuple, None]:
    if len(path) > MAX_DEPTH:
        raise ScenarioError(f"{_dotted(path[:3])}...: nested more than {MAX_DEPTH} levels deep")
    out = {path: None}
    if isinstance(data, Mapping):
        for k, v in data.items():
            out.update(_paths(v, path + (k,)))
    elif isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            out.update(_paths(v, path + (i,)))
    return out


def _read_text(path: Path, label: str) -> str:
    """The UTF-8 text of a scenario file, read with bounds: size, text (not binary) and encoding."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(
            f"cannot read scenario file {label}: {exc.strerror or exc}; check the path and its permissions"
        ) from exc
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(
            f"{label} is larger than {MAX_FILE_BYTES // 1024} KiB, far more than a scenario file needs; "
            f"is it the right file? Split it into several scenario files"
        )
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff") or raw[:4] in (b"\xff\xfe\x00\x00", b"\x00\x00\xfe\xff"):
        raise ScenarioError(
            f"{label} is UTF-16 or UTF-32 encoded text (it starts with a byte-order mark); save it as UTF-8"
        )
    if b"\x00" in raw:
        raise ScenarioError(
            f"{label} is a binary file, not a YAML scenario file (it holds NUL bytes); name a .yaml file"
        )
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"{label} is not UTF-8 text (byte {exc.start} is {raw[exc.start : exc.start + 1]!r}): is it a binary "
            f"file? Save the scenario file as UTF-8"
        ) from None


def read_yaml(path: str | Path) -> Any:
    """Read a YAML data file (a sweep's grid file, say) with the bounds of scenario files.

    At most :data:`MAX_FILE_BYTES` of UTF-8 text, nested at most
    :data:`MAX_DEPTH` levels, no anchors or aliases, no tags, no duplicate
    keys; YAML 1.2 numbers (``1e3`` is a float).

    Raises
    ------
    ScenarioError
        Naming the file, the line where known, and the fix.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> f = pathlib.Path(tempfile.mkdtemp()) / "grid.yaml"
    >>> _ = f.write_text("decay: [1, 3, 1e1]")
    >>> read_yaml(f)
    {'decay': [1, 3, 10.0]}
    """
    p = Path(path)
    if p.is_dir():
        raise ScenarioError(f"{str(path)!r} is a folder; name a YAML file")
    data, _ = _parse_yaml(_read_text(p, str(p)), p.name)
    return data


def _yaml_with_lines(text: str, name: str) -> tuple[Any, _Source]:
    data, lines = _parse_yaml(text, name)
    return data, _Source(name, lines)

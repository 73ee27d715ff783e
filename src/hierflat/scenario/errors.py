"""ScenarioError and the positions in scenario data that error messages name (field path, file line)."""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any


class ScenarioError(ValueError):
    """A scenario file or value is invalid; the message names the field and the expected form.

    Attributes
    ----------
    path : str
        Dotted path of the offending field, e.g. ``"scenarios.two_level.decay"``.
    """

    def __init__(self, message: str, *, path: str = ""):
        super().__init__(message)
        self.path = path


# tracebacks and reprs name the class where users import it from
ScenarioError.__module__ = "hierflat.scenario"


def _dotted(path: Sequence) -> str:
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + str(p)
    return out or "<root>"


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _suggest(word: str, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return f"did you mean {close[0]!r}? " if close else ""


@dataclass(frozen=True)
class _Source:
    """Where a scenario's data came from: a name and the line of each path (None when unknown)."""

    name: str
    lines: Mapping[tuple, int | None]


@dataclass(frozen=True)
class _At:
    """A position in the scenario data, for error messages."""

    path: tuple
    src: _Source
    scenario: tuple = ()  # ("scenarios", name): paths under it may be inherited from "defaults"

    def __truediv__(self, key) -> _At:
        return _At(self.path + (key,), self.src, self.scenario)

    @property
    def dotted(self) -> str:
        return _dotted(self.path)

    def _where(self) -> str:
        lines = self.src.lines
        if not lines:
            return ""

        def deepest(p: tuple, floor: int) -> tuple | None:
            for k in range(len(p), floor - 1, -1):
                if p[:k] in lines:
                    return p[:k]
            return None

        own = deepest(self.path, 0)
        sc = self.scenario
        if sc and self.path[: len(sc)] == sc and len(self.path) > len(sc):
            rest = self.path[len(sc) :]
            dflt = deepest(("defaults",) + rest, 2)
            if dflt is not None and (own is None or len(dflt) - 1 > len(own) - len(sc)):
                line = lines[dflt]
                at_line = f", {self.src.name} line {line}" if line is not None else ""
                return f" (inherited from {_dotted(dflt)}{at_line})"
        if own is not None and lines.get(own) is not None:
            return f" ({self.src.name}, line {lines[own]})"
        return ""

    def error(self, message: str) -> ScenarioError:
        return ScenarioError(f"{self.dotted}: {message}{self._where()}", path=self.dotted)

    def expected(self, form: str, got: Any) -> ScenarioError:
        return self.error(f"expected {form}, got {_show(got)}")


@contextmanager
def _blame(at: _At, what: str = ""):
    """Re-raise errors of a build step as a ScenarioError naming the field (the cause is chained)."""
    try:
        yield
    except ScenarioError:
        raise
    except (ValueError, TypeError, RuntimeError, ArithmeticError, LookupError, ImportError) as exc:
        prefix = f"{what}: " if what else ""
        raise at.error(f"{prefix}{type(exc).__name__}: {exc}") from exc

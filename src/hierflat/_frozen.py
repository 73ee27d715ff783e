"""A read-only mapping that pickles.

:class:`types.MappingProxyType` gives read-only views but cannot be pickled
(``cannot pickle 'mappingproxy' object``), which made every design object that
holds one impossible to save or send to a worker process.  :class:`FrozenMap`
behaves like a read-only view of its own private copy of the data and pickles
as that copy.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

__all__ = ["FrozenMap", "ReadOnlyArrays"]


class FrozenMap(Mapping):
    """An immutable mapping (a picklable stand-in for ``MappingProxyType``).

    Item assignment and deletion raise ``TypeError``, like a mapping proxy.
    The data is copied on construction, so later changes to the argument do
    not show through.

    Examples
    --------
    >>> import pickle
    >>> fm = FrozenMap({"w1": 2})
    >>> fm["w1"], dict(fm), pickle.loads(pickle.dumps(fm)) == fm
    (2, {'w1': 2}, True)
    """

    __slots__ = ("_data",)

    def __init__(self, data: Mapping | Any = ()) -> None:
        try:
            object.__getattribute__(self, "_data")
        except AttributeError:
            object.__setattr__(self, "_data", dict(data))
            return
        raise TypeError(f"{type(self).__name__} is read-only: it cannot be initialised again")

    def __getitem__(self, key):
        return self._data[key]

    def __iter__(self) -> Iterator:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __contains__(self, key) -> bool:
        return key in self._data

    def __reversed__(self) -> Iterator:
        return reversed(self._data)

    def __setattr__(self, name, value):
        raise AttributeError(f"{type(self).__name__} is read-only")

    def __delattr__(self, name):
        raise AttributeError(f"{type(self).__name__} is read-only")

    def copy(self) -> dict:
        """A plain (mutable) ``dict`` copy, as ``MappingProxyType.copy`` gives."""
        return dict(self._data)

    def __or__(self, other):
        if not isinstance(other, Mapping):
            return NotImplemented
        return {**self._data, **other}

    def __ror__(self, other):
        if not isinstance(other, Mapping):
            return NotImplemented
        return {**other, **self._data}

    def __reduce__(self):
        return (type(self), (dict(self._data),))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._data!r})"


class ReadOnlyArrays:
    """Mixin for immutable objects that hold numpy arrays: read-only arrays stay read-only through pickling.

    numpy unpickles every array writeable; the attributes that were read-only arrays when the object was
    pickled (its matrices, start states, ...) are made read-only again when it is unpickled, so that a design
    sent to a worker process and back cannot be changed in place, there or here.
    """

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_readonly_arrays"] = tuple(
            k for k, v in state.items() if isinstance(v, np.ndarray) and not v.flags.writeable
        )
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        for k in state.pop("_readonly_arrays", ()):
            state[k].setflags(write=False)
        self.__dict__.update(state)

"""Memoization of values derived from immutable design objects, valid while the object lives."""

from __future__ import annotations

import weakref

__all__ = ["memoize_on"]


def memoize_on(owner, key, obj, make):
    """``make()`` memoized in ``owner._engine_memo`` under (key, id(obj)), valid while ``obj`` lives.

    The value is a deterministic function of the (immutable) ``obj``; the memo never changes results.
    An ``owner`` without a memo (or an ``obj`` that cannot be weakly referenced) computes every time.

    Examples
    --------
    >>> class Owner:
    ...     def __init__(self):
    ...         self._engine_memo = {}
    >>> class Plan:
    ...     pass
    >>> o, p = Owner(), Plan()
    >>> memoize_on(o, "answer", p, lambda: 42), len(o._engine_memo)
    (42, 1)
    >>> del p
    >>> len(o._engine_memo)
    0
    """
    memo = getattr(owner, "_engine_memo", None)
    if memo is None:
        return make()
    k = (key, id(obj))
    hit = memo.get(k)
    if hit is not None and hit[0]() is obj:
        return hit[1]
    value = make()
    try:  # the entry goes when obj does
        memo[k] = (weakref.ref(obj, lambda _ref, m=memo, k=k: m.pop(k, None)), value)
    except TypeError:  # not weak-referenceable: do not memoize
        pass
    return value

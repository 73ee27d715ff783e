"""The compiled engine's two builds of one closed loop, the C compiler's and numba's, give the same bits.

The engine generates one module per closed-loop structure; numba compiles that text, and where a C
compiler is installed the engine builds its translation to C instead ($HIERFLAT_JIT, default auto).
Both run the same operations in the same order, so every array of a result is equal to the bit: on
the paper's two hierarchies with sampled noise (segments, offsets swapped at output times), through a
batch, and on the unicycle whose run ends at a located crossing of the singular set.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hierflat.controllers import ThreeLevelController, TwoLevelController
from hierflat.engine import RunSpec, simulate_batch
from hierflat.export import find_compiler
from hierflat.linearization import feedback_linearize
from hierflat.models import catalog, quadrotor
from hierflat.noise import ConstantBias, GaussianNoise
from hierflat.planning import straight_line
from hierflat.simfunction import simulation_function
from hierflat.simulation import simulate
from hierflat.systems import LinearSystem

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")

PLAN = straight_line([1, 2, 3], [5, 7, 8], 0.0, 4.0)


def _arrays(res) -> dict:
    values = {f.name: getattr(res, f.name) for f in dataclasses.fields(res)}
    return {k: v for k, v in values.items() if isinstance(v, np.ndarray)}


def _assert_same_bits(a, b):
    fa, fb = _arrays(a), _arrays(b)
    assert fa.keys() == fb.keys()
    for name in fa:
        assert np.array_equal(fa[name], fb[name], equal_nan=True), name
    for name in ("status", "t_stop", "bound", "bound_held", "message"):
        assert getattr(a, name) == getattr(b, name), name


def _both(monkeypatch, run):
    out = {}
    for jit in ("c", "numba"):
        monkeypatch.setenv("HIERFLAT_JIT", jit)
        out[jit] = run()
    return out["c"], out["numba"]


@pytest.mark.parametrize("three", [False, True], ids=["two-level", "three-level"])
def test_the_paper_loops_with_sampled_noise(monkeypatch, quad_design, paper_sf3, paper_sf10, three):
    ctl = (
        ThreeLevelController(quad_design, paper_sf10, PLAN, [40, 70, 50, 12])
        if three
        else TwoLevelController(quad_design, paper_sf3, PLAN)
    )
    kw = dict(t_eval=np.linspace(0.0, 4.0, 97), noise=GaussianNoise(0.01, rate=20.0, seed=5))
    c, nb = _both(monkeypatch, lambda: simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 4.0), **kw))
    assert c.method.startswith("compiled") and c.status.value == "ok"
    _assert_same_bits(c, nb)


def test_a_batch(monkeypatch, quad_design, paper_sf3):
    ctl = TwoLevelController(quad_design, paper_sf3, PLAN)
    x0 = np.asarray(quadrotor.PAPER_XE0, dtype=float)
    runs = [RunSpec(ctl, x0, noise=ConstantBias(b)) for b in (0.0, 0.03, -0.05)]
    c, nb = _both(monkeypatch, lambda: simulate_batch(quadrotor.full_model(), runs, (0.0, 4.0)))
    fc, fn = _arrays(c), _arrays(nb)
    assert fc.keys() == fn.keys() and len(fc) >= 5
    for name in fc:
        if fc[name].dtype.kind == "f":
            assert np.array_equal(fc[name], fn[name], equal_nan=True), name
        else:
            assert np.array_equal(fc[name], fn[name]), name


def test_a_run_that_ends_at_a_located_crossing(monkeypatch):
    lin = feedback_linearize(catalog.unicycle(), prolong="auto")
    sf = simulation_function(LinearSystem.brunovsky([2, 2]), decay=1.0)
    ctl = TwoLevelController(lin, sf, straight_line([0.0, 0.0], [-6.0, 0.0], 0.0, 10.0))
    x0 = np.array([0.0, 0.0, 0.0, 1.0])
    c, nb = _both(monkeypatch, lambda: simulate(catalog.unicycle(), ctl, x0, (0.0, 10.0), t_eval=201))
    assert c.status.value == "singular" and "crossed the singular set" in c.message
    _assert_same_bits(c, nb)

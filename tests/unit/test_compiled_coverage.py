"""What the compiled engine runs (held plans included), and the one warning where it cannot."""

import warnings

import numpy as np
import pytest

import hierflat as hf
from hierflat.models import catalog


@pytest.fixture(scope="module")
def joint():
    plant = catalog.flexible_joint()
    lin = hf.feedback_linearize(plant)
    return plant, lin, hf.simulation_function(lin.linear_system, decay=2.0)


def test_a_held_plan_runs_compiled_and_agrees_with_scipy(joint):
    plant, lin, sf = joint
    plan = hf.straight_line([0.0], [0.5], 0.0, 2.0, hold=True)
    ctl = hf.TwoLevelController(lin, sf, plan)
    with warnings.catch_warnings():
        warnings.simplefilter("error", hf.errors.FallbackWarning)
        fast = hf.simulate(plant, ctl, [0.0] * 4, (0.0, 5.0), rtol=1e-11, atol=1e-13)
    assert fast.method.startswith("compiled") and fast.status is hf.Status.OK
    ref = hf.simulate(plant, ctl, [0.0] * 4, (0.0, 5.0), method="DOP853", rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(fast.x, ref.x, atol=1e-8)
    np.testing.assert_allclose(fast.eta[fast.t > 2.0], 0.5)  # z(tf) held after tf
    batch = hf.simulate_batch(plant, [hf.RunSpec(ctl, np.zeros(4))], (0.0, 5.0), rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(batch.x_final[0], fast.x[-1], atol=1e-12)


def test_a_fallback_warns_once_and_says_why(joint):
    plant, lin, sf = joint
    ctl = hf.TwoLevelController(lin, sf, hf.straight_line([0.0], [0.5], 0.0, 2.0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        for _ in range(3):
            res = hf.simulate(plant, ctl, [0.0] * 4, (0.0, 2.0), disturbance=lambda t: np.array([0.1 * np.sin(t)]))
    fallbacks = [w for w in caught if issubclass(w.category, hf.errors.FallbackWarning)]
    assert len(fallbacks) == 1
    assert "time-varying (callable) disturbance" in str(fallbacks[0].message)
    assert res.method == "RK45"
    with warnings.catch_warnings():  # choosing scipy knowingly does not warn
        warnings.simplefilter("error", hf.errors.FallbackWarning)
        hf.simulate(plant, ctl, [0.0] * 4, (0.0, 2.0), method="RK45", disturbance=lambda t: np.zeros(1))


def test_constant_buffer_indices_are_folded_and_nothing_else():
    from hierflat.sim.kernels import _fold_offsets

    c = {"B_DV": 200, "S_PEAKS": 7, "B_ST": 40, "NSM": 24, "P_BASE": 500, "P_X": 505}
    text = "\n".join([
        "a = B[B_DV + 14]", "b = B[B_ST + S_PEAKS + 3]", "c = B[P_X + 0] + B[P_BASE + 2]",
        "d = B[k * NSM + 3]", "e = B[x + 3]", "f = B[B_DVX + 1]", "g = B[(B_DV + 1)]", "h = Y[nout, B_DV + 1]",
        "i = B[B_DV]",
    ])  # fmt: skip
    out = _fold_offsets(text, c).splitlines()
    assert out[:3] == ["a = B[214]", "b = B[50]", "c = B[505] + B[502]"]
    assert out[3:] == text.splitlines()[3:]  # a variable, a product, an unknown name, parentheses, 2-D: as written

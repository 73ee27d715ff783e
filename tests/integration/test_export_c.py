"""The C export: built with the system compiler (strict C99), equal to the Python controller, flown in the loop."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from hierflat import TrackingLoop, TwoLevelController, export_c
from hierflat.errors import SingularityError
from hierflat.export import C_FLAGS, EQUAL_RTOL, CLibrary, build_c
from hierflat.scenario import load_scenarios
from hierflat.sim.plant_loop import PlantLoop

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc) on this machine")

#: (scenario file, scenario): the quadrotor's two hierarchies and four other shipped systems, among them an
#: input transformation (the car's v = v_t / cos(θ0 − θ1)), a piecewise plan (the maze), no prolongation
#: (the flexible joint, NC = 0 for two levels) and a bicycle's three-level loop.
CASES = [
    ("paper_quadrotor", "two_level"),
    ("paper_quadrotor", "three_level"),
    ("car_trailer", "two_level"),
    ("unicycle_maze", "two_level"),
    ("flexible_joint", "two_level"),
    ("bicycle", "three_level"),
]


@pytest.fixture(scope="module")
def built():
    cache = {}

    def get(file, name):
        if (file, name) not in cache:
            cache[(file, name)] = load_scenarios(file)[name].build()
        return cache[(file, name)]

    return get


def _python(controller, x, c):
    """The Python controller read as the export's arrays (independently of hierflat.export)."""
    lin = controller.linearization
    n0 = lin.system.n
    n_prol = lin.n - n0
    loop = PlantLoop.build(lin.system, lin)

    def run(t):
        xe = np.concatenate([x, c[:n_prol]])
        wext = np.asarray(controller.output(t, xe, c[n_prol:]), dtype=float)
        wt = loop.plant_inputs(xe, wext)
        tr = lin.input_transform
        if tr is not None:
            import sympy as sp

            sub = dict(zip(lin.system.states, x)) | dict(zip(tr.new_inputs, wt)) | dict(tr.params)
            wt = np.array([float(e.subs(sub)) for e in tr.alpha + tr.beta * sp.Matrix(tr.new_inputs)])
        dc = np.concatenate([loop.derivative(xe, wext)[n0:], controller.derivative(t, xe, c[n_prol:])])
        return wt, dc

    return run


@pytest.mark.parametrize("file,name", CASES)
def test_output_and_derivative_equal_the_python_controller(file, name, built, tmp_path):
    b = built(file, name)
    exp = export_c(b.controller, tmp_path, name="ctl", x0=b.x0)
    assert exp.check is not None and exp.check.states == 64
    assert all(k.checked for k in exp.check.kernels)
    assert exp.check.output_error <= EQUAL_RTOL and exp.check.derivative_error <= EQUAL_RTOL
    lib = exp.build()
    x0 = np.asarray(b.x0, dtype=float)
    n0 = exp.nx
    code, c0 = lib.init(x0[:n0])
    assert code == 0
    rng = np.random.default_rng(7)  # other states than the export's own check
    compared = 0
    for _ in range(20):
        x = x0[:n0] + 0.1 * (1 + np.abs(x0[:n0])) * rng.standard_normal(n0)
        c = c0 + 0.1 * (1 + np.abs(c0)) * rng.standard_normal(c0.size)
        t = float(rng.uniform(exp.code.t0, exp.code.tf))
        cw, w = lib.output(t, x, c)
        cd, dc = lib.derivative(t, x, c)
        try:
            rw, rdc = _python(b.controller, x, c)(t)
        except SingularityError:
            assert cw == 1 and cd == 1 and np.all(np.isnan(w))
            continue
        assert cw == 0 and cd == 0
        assert np.max(np.abs(w - rw)) <= EQUAL_RTOL * np.max(np.abs(rw))
        assert np.max(np.abs(dc - rdc), initial=0.0) <= EQUAL_RTOL * max(np.max(np.abs(rdc), initial=0.0), 1e-300)
        compared += 1
    assert compared >= 15


def test_init_matches_the_protocol_initial_state(built, tmp_path):
    b = built("paper_quadrotor", "three_level")
    exp = export_c(b.controller, tmp_path, name="q3", x0=b.x0, check=False)
    code, c = exp.build().init(np.asarray(b.x0)[:12])
    assert code == 0
    assert np.array_equal(c[:2], np.asarray(b.x0)[12:])  # the compensators start at the design's start
    assert np.allclose(c[2:], b.controller.initial_state(np.asarray(b.x0)), rtol=0, atol=1e-15)


def test_the_files_are_strict_self_contained_c99(built, tmp_path):
    b = built("paper_quadrotor", "two_level")
    exp = export_c(b.controller, tmp_path, name="quad", x0=b.x0, check=False)
    names = sorted(p.name for p in exp.files)
    assert names == ["CMakeLists.txt", "Makefile", "README.md", "quad.c", "quad.h"]
    src = (tmp_path / "quad.c").read_text()
    assert re.findall(r"#include\s*(\S+)", src) == ["<math.h>", '"quad.h"']
    assert not re.search(r"\b(malloc|calloc|realloc|free|printf|static\s+double\s+\w+\s*(\[|=))", src)
    assert {"-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"} <= set(C_FLAGS)
    hdr = (tmp_path / "quad.h").read_text()
    for decl in ("int quad_init(const double x0[QUAD_NX], double c[QUAD_NC]);",
                 "int quad_output(double t, const double x[QUAD_NX], const double c[QUAD_NC], double w[QUAD_NW]);",
                 "int quad_step(double t, double dt, const double x[QUAD_NX], double c[QUAD_NC], double w[QUAD_NW]);",
                 "#define QUAD_NX 12", "#define QUAD_NW 4", "#define QUAD_NC 2"):  # fmt: skip
        assert decl in hdr
    # make builds it with the strict flags; nothing in the object can change (no data or bss: reentrant)
    subprocess.run(["make", "-C", str(tmp_path)], check=True, capture_output=True)
    assert (tmp_path / "libquad.a").exists() and (tmp_path / "libquad.so").exists()
    size = subprocess.run(["size", "-A", str(tmp_path / "quad.o")], capture_output=True, text=True, check=True)
    sections = {ln.split()[0]: int(ln.split()[1]) for ln in size.stdout.splitlines()[2:] if len(ln.split()) >= 2}
    assert sections.get(".data", 0) == 0 and sections.get(".bss", 0) == 0
    readme = (tmp_path / "README.md").read_text()
    for text in ("quad_init(x, c);", "quad_step(t, dt, x, c, w)", "| 5 | `psi` | rad |", "| 0 | `w1` | m/s² |",
                 "| 1 | `w1_dot` | m/s³ |"):  # fmt: skip
        assert text in readme


@pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake is not installed")
def test_cmake_builds_the_export(built, tmp_path):
    b = built("car_trailer", "two_level")
    export_c(b.controller, tmp_path / "src", name="car", x0=b.x0, check=False)
    build = tmp_path / "build"
    subprocess.run(["cmake", "-S", str(tmp_path / "src"), "-B", str(build), "-DCMAKE_C_FLAGS=-Werror"],
                   check=True, capture_output=True)  # fmt: skip
    subprocess.run(["cmake", "--build", str(build)], check=True, capture_output=True)
    assert list(build.glob("libcar.*"))


def test_return_codes_leave_the_outputs_untouched(built, tmp_path):
    b = built("paper_quadrotor", "two_level")
    lib = export_c(b.controller, tmp_path, name="q", x0=b.x0, check=False).build()
    x = np.asarray(b.x0)[:12]
    code, c = lib.init(x)
    # zero thrust: the decoupling matrix is singular
    code, w = lib.output(1.0, x, [0.0, 0.0])
    assert code == 1 and np.all(np.isnan(w))
    code, w, c_after = lib.step(1.0, 0.002, x, [0.0, 0.0])
    assert code == 1 and np.all(np.isnan(w)) and np.array_equal(c_after, [0.0, 0.0])
    # outside the plan's [0, 20] (not held)
    assert lib.output(-0.5, x, c)[0] == 2 and lib.output(20.5, x, c)[0] == 2
    assert lib.output(20.0, x, c)[0] == 0
    for dt in (0.0, -0.01, float("nan"), float("inf")):
        assert lib.step(1.0, dt, x, c)[0] == 3
    with pytest.raises(ValueError, match="x must have 12 entries"):
        lib.output(0.0, x[:5], c)


def test_step_integrates_the_controller_state(built, tmp_path):
    """NAME_step: w at t, then c advanced over the tick as dc/dt = NAME_derivative with x held (fourth order)."""
    b = built("paper_quadrotor", "three_level")
    lib = export_c(b.controller, tmp_path, name="q", x0=b.x0, check=False).build()
    x = np.asarray(b.x0)[:12]
    _, c = lib.init(x)

    def f(t, cc):
        return lib.derivative(t, x, cc)[1]

    def fine(dt, n=200):  # the ODE solved accurately (RK4 with n steps)
        cc, h = c.copy(), dt / n
        for k in range(n):
            t = 2.0 + k * h
            k1 = f(t, cc)
            k2 = f(t + h / 2, cc + h / 2 * k1)
            k3 = f(t + h / 2, cc + h / 2 * k2)
            k4 = f(t + h, cc + h * k3)
            cc = cc + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return cc

    errs = []
    for dt in (0.004, 0.002):
        code, w, c1 = lib.step(2.0, dt, x, c)
        assert code == 0 and np.array_equal(w, lib.output(2.0, x, c)[1])
        errs.append(np.max(np.abs(c1 - fine(dt))))
        print(f"dt {dt}: change {np.max(np.abs(c1 - c)):.3e}, error {errs[-1]:.3e}")
    assert errs[1] < 1e-5 * np.max(np.abs(c1 - c))  # (x held far from the plan: c moves fast)
    assert 20 < errs[0] / errs[1] < 45  # local error of a fourth-order step: O(dt^5), ratio 2^5 = 32


def test_software_in_the_loop_at_500_hz_keeps_the_bound(built, tmp_path):
    b = built("paper_quadrotor", "two_level")
    exp = export_c(b.controller, tmp_path, name="quad", x0=b.x0)
    res = exp.software_in_the_loop(b.plant, b.x0, rate=500.0)
    print(res.summary())
    assert res.status.value == "ok" and res.t.size == 10001
    assert res.bound_held and np.max(res.bounded_error) <= res.bound
    assert res.continuous.bound_held and res.bound == res.continuous.bound
    # the sampled run moved little from the continuous-time one, and the report says by how much
    assert 0 < res.output_deviation < 0.01
    assert f"{res.output_deviation:.3e}" in res.summary()
    # a slow tick moves it further: the figure measures the sampling, not a constant
    slow = exp.software_in_the_loop(b.plant, b.x0, rate=50.0)
    assert slow.output_deviation > 5 * res.output_deviation


def test_float_build_error_is_measured(built, tmp_path):
    b = built("paper_quadrotor", "two_level")
    exp = export_c(b.controller, tmp_path, name="qf", x0=b.x0, precision="float")
    print(exp.summary())
    assert exp.check.float_error is not None and 0 < exp.check.float_error < 1e-4
    assert "float " in (tmp_path / "qf.h").read_text() and "double" not in (tmp_path / "qf.c").read_text()
    lib = exp.build()
    assert isinstance(lib, CLibrary) and lib.precision == "float"
    assert lib.init(np.asarray(b.x0)[:12])[0] == 0


def test_bad_input_is_refused_with_the_rule(built, tmp_path):
    b = built("paper_quadrotor", "two_level")
    for bad in ("9lives", "int", "_hidden", "has space", "a-b", "", "x" * 40, 3):
        with pytest.raises(ValueError, match="C identifier"):
            export_c(b.controller, tmp_path, name=bad, x0=b.x0)

    class PD:
        n_states = 0

        def initial_state(self, x):
            return np.zeros(0)

        def output(self, t, x, c):
            return -x[:4]

        def derivative(self, t, x, c):
            return np.zeros(0)

    with pytest.raises(TypeError, match="class PD"):
        export_c(PD(), tmp_path, name="pd")
    ctl = b.controller
    with pytest.raises(ValueError, match="compensator_start"):
        export_c(ctl, tmp_path, name="q")
    with pytest.raises(ValueError, match="x0 must be 14"):
        export_c(ctl, tmp_path, name="q", x0=[1.0, 2.0])
    with pytest.raises(ValueError, match="precision"):
        export_c(ctl, tmp_path, name="q", x0=b.x0, precision="half")
    yaw = TrackingLoop([2, 1], reference=lambda t: [0.1 * t, 0.1, 0.0])
    moving = TwoLevelController(ctl.linearization, ctl.simulation_function, ctl.plan, auxiliary={"phi": yaw})
    with pytest.raises(ValueError, match="time-varying auxiliary reference"):
        export_c(moving, tmp_path, name="q", x0=b.x0)

    class Wavy:
        t0, tf = 0.0, 20.0

        def z(self, t):
            return np.array([np.sin(t), np.cos(t), 0.1 * t]) + np.array([1.0, 0.1, 2.0])

        def v(self, t):
            return np.array([np.cos(t), -np.sin(t), 0.1])

    with pytest.raises(ValueError, match="plan of class Wavy, which is not polynomial"):
        export_c(ctl.with_plan(Wavy()), tmp_path, name="q", x0=b.x0)


def test_build_errors_name_the_compiler_output(tmp_path):
    (tmp_path / "broken.c").write_text("int broken(void) { return }\n")
    with pytest.raises(RuntimeError, match="rejected the export"):
        build_c(tmp_path, "broken")


# ---------------------------------------------------------------------------- found by a hostile review
def _tanks():
    """Two tanks in cascade (Torricelli outflow sqrt(2 g h)): defined only for h >= 0."""
    import sympy as sp

    import hierflat as hf

    h1, h2, u = sp.symbols("h1 h2 u", real=True)
    g, a1, a2 = sp.symbols("g a1 a2", positive=True)
    sysm = hf.ControlAffineSystem(
        states=[h1, h2], inputs=[u], f=[-a1 * sp.sqrt(2 * g * h1), a1 * sp.sqrt(2 * g * h1) - a2 * sp.sqrt(2 * g * h2)],
        g=[[1], [0]], outputs=[h2], params={g: 9.81, a1: 0.05, a2: 0.04}, name="two tanks",
    )  # fmt: skip
    lin = hf.feedback_linearize(sysm)
    sf = hf.simulation_function(lin.linear_system, hf.abstract(lin.linear_system), decay=1.0, R="zero_lag")
    return sysm, hf.TwoLevelController(lin, sf, hf.straight_line([0.3], [0.4], 0.0, 20.0))


def test_a_model_with_a_restricted_domain_exports_and_says_where_it_is_undefined(tmp_path):
    plant, ctl = _tanks()
    exp = export_c(ctl, tmp_path, name="tanks", x0=[0.4, 0.32])
    assert exp.check is not None and exp.check.undefined > 0  # states with a negative level were drawn
    lib = exp.build()
    assert lib.output(1.0, [-0.1, 0.3], [])[0] == 4  # sqrt of a negative level: undefined, not numbers
    res = exp.software_in_the_loop(plant, [0.4, 0.32], rate=500.0)
    assert res.status.value == "ok" and res.output_deviation < 1e-3


def test_non_finite_states_return_4_and_leave_the_outputs(built, tmp_path):
    b = built("paper_quadrotor", "three_level")
    lib = export_c(b.controller, tmp_path, name="q", x0=b.x0, check=False).build()
    x = np.asarray(b.x0)[:12].copy()
    code, c = lib.init(x)
    for bad in (np.nan, np.inf):
        xb = x.copy()
        xb[7] = bad
        assert lib.output(1.0, xb, c)[0] == 4 and lib.derivative(1.0, xb, c)[0] == 4
        code, w, c_after = lib.step(1.0, 0.002, xb, c)
        assert code == 4 and np.all(np.isnan(w)) and np.array_equal(c_after, c)
        assert lib.init(xb)[0] == 4
        cb = c.copy()
        cb[5] = bad
        assert lib.output(1.0, x, cb)[0] == 4


def test_rebuilding_another_design_in_the_same_folder_loads_the_new_one(built, tmp_path):
    b = built("unicycle", "two_level")
    ctl = b.controller
    ea = export_c(ctl, tmp_path, name="u", x0=b.x0, check=False)
    a = ea.build()
    other = ctl.with_plan(type(ctl.plan)(t0=ctl.plan.t0, tf=ctl.plan.tf, z0=ctl.plan.z0, zf=-np.asarray(ctl.plan.zf)))
    bb = export_c(other, tmp_path, name="u", x0=b.x0, check=False).build()
    x = np.asarray(b.x0)[: a.nx]
    _, c = a.init(x)
    wa, wb = a.output(5.0, x, c)[1], bb.output(5.0, x, c)[1]
    assert np.allclose(wb, _python(other, x, c)(5.0)[0], rtol=1e-12) and not np.allclose(wa, wb)
    # the first export object still builds its own design, though the folder now holds the second's files
    assert np.array_equal(ea.build().output(5.0, x, c)[1], wa)


def test_the_last_tick_before_the_plan_ends_succeeds(built, tmp_path):
    b = built("paper_quadrotor", "two_level")
    lib = export_c(b.controller, tmp_path, name="q", x0=b.x0, check=False).build()
    x = np.asarray(b.x0)[:12]
    _, c = lib.init(x)
    assert lib.step(19.999, 0.002, x, c)[0] == 0 and lib.step(20.0, 0.002, x, c)[0] == 0
    assert lib.step(20.01, 0.002, x, c)[0] == 2


def test_header_is_usable_from_cpp_and_subclasses_with_another_law_are_refused(built, tmp_path):
    b = built("paper_quadrotor", "two_level")
    exp = export_c(b.controller, tmp_path, name="q", x0=b.x0, check=False)
    assert 'extern "C" {' in (tmp_path / "q.h").read_text()

    class Tweaked(TwoLevelController):
        def output(self, t, x, c=None):
            return 1.1 * super().output(t, x, c)

    ctl = b.controller
    tweaked = Tweaked(ctl.linearization, ctl.simulation_function, ctl.plan)
    with pytest.raises(TypeError, match="subclass of TwoLevelController that overrides output"):
        export_c(tweaked, tmp_path, name="q", x0=b.x0)
    with pytest.raises(ValueError, match="give one of the two"):
        export_c(ctl, tmp_path, name="q", x0=b.x0, compensator_start=[9.0, 0.0])
    with pytest.raises(ValueError, match="cannot start there"):  # zero thrust: the start is singular
        export_c(ctl, tmp_path, name="q", compensator_start=[0.0, 0.0])
    assert exp.nc == 2


def test_a_float_export_refuses_numbers_beyond_single_precision(tmp_path):
    import sympy as sp

    import hierflat as hf

    p, v, u = sp.symbols("p v u", real=True)
    m = sp.Symbol("m", positive=True)
    sysm = hf.ControlAffineSystem(states=[p, v], inputs=[u], f=[v, 0], g=[[0], [1 / m]], outputs=[p],
                                  params={m: 1e-45}, name="tiny mass")  # fmt: skip
    lin = hf.feedback_linearize(sysm)
    sf = hf.simulation_function(lin.linear_system, hf.abstract(lin.linear_system), decay=1.0, R="zero_lag")
    ctl = hf.TwoLevelController(lin, sf, hf.straight_line([0.0], [1.0], 0.0, 5.0))
    with pytest.raises(ValueError, match="single precision"):
        export_c(ctl, tmp_path, name="tiny", precision="float")
    assert export_c(ctl, tmp_path / "d", name="tiny").check.output_error <= EQUAL_RTOL


def test_three_level_sil_reports_the_plants_error_beside_the_reference_bound(built, tmp_path):
    b = built("paper_quadrotor", "three_level")
    exp = export_c(b.controller, tmp_path, name="q3", x0=b.x0)
    res = exp.software_in_the_loop(b.plant, b.x0, rate=500.0)
    text = res.summary()
    assert "covers the reference only" in text and "The plant's ‖y − η‖ reached" in text
    assert f"{np.max(res.output_error):.4g}" in text
    assert "the state by at most" in text and res.state_deviation >= res.output_deviation / 2
    readme = (tmp_path / "README.md").read_text()
    assert "starts xi_d at the design's constant" in readme  # (the paper's nominal ξ_d(t0))

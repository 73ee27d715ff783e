"""The closed loop built as C (hierflat.sim.emit_native, hierflat.sim.native): numba's semantics kept to the
bit, the subset's edges refused, and the library treated as code in the kernel cache."""

from __future__ import annotations

import math
import os
import stat
import warnings

import numpy as np
import pytest

from hierflat.export import find_compiler
from hierflat.sim import native
from hierflat.sim.emit_native import NativeUnsupported, c_module

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")

# Python semantics where C's differ (floor division and modulo of negative integers, true division of
# integers, the order of min/max with NaN, chained comparisons, constant integer powers as numba's
# unrolled products, reversed ranges, int/float joins of one local), each a function numba compiles.
SNIPPETS = """
import math
import numpy as np
from numba import njit

K = 3
HALF = 0.5
BIG = 1000
P_BASE = 7
P_X = P_BASE + 2


@njit("float64(float64, float64)", error_model="numpy")
def minmax(a, b):
    return max(a, b) - 2.0 * min(a, b) + max(a, b, HALF) * 3.0 - min(b, a, -HALF)


@njit("int64(int64, int64)", error_model="numpy")
def floors(a, b):
    return (a // b) * 1000 + a % b


@njit("float64(float64, float64)", error_model="numpy")
def constants_and_booleans(x, y):
    # a math function of constants is computed by the C library at run time, as numba's is (a compiler
    # folds it with its own correctly rounded arithmetic, which can differ in the last bit); booleans as
    # common subexpressions are (_c0 = x < y) in and/or
    _c0 = x < y
    _c1 = _c0 and not (x == y)
    k = math.tanh(0.7) + math.erf(0.31622776601683794) + math.erfc(5.0 / 3.0) + math.gamma(2.0 / 7.0)
    return (k * x if (_c1 or y > 2.0) else math.acosh(4.0 / 3.0) - x) + math.atanh(1.0 / 60.0)


@njit("int64(int64, int64)", error_model="numpy")
def wraps(a, b):
    return a * b + a * a  # (int64 overflow wraps in numba; -fwrapv in C)


@njit("float64(float64, float64)", error_model="numpy")
def float_floors(a, b):
    return (a // b) * 1000.0 + a % b + math.atan2(a % b, -1.0)


@njit("float64(int64, int64)", error_model="numpy")
def truediv(a, b):
    return a / b + (K if a < b < 2 * a else 7.5)


@njit("float64(float64)", error_model="numpy")
def powers(x):
    return x ** 5 + x ** 0 + x ** 2 + x ** 0.5 + (x * x) ** 1.5 + x ** HALF + x ** 70 + x ** BIG + x ** 70000


@njit("float64(float64, int64)", error_model="numpy")
def loops(x, n):
    acc = 0
    for k in range(n, -1, -1):
        acc = acc * x + k
    i = 0
    while i < n and not (acc > 1e300):
        acc += HALF
        i += 1
        if i == K:
            continue
        acc /= 1.5
    return acc


@njit("float64(float64)", error_model="numpy")
def functions(x):
    y = math.atan2(x, 1.5) + math.copysign(1.0, x) + math.hypot(x, 2.0) + abs(x) + x % 0.7 + (-x) % 0.7
    y += math.exp(-x * x) + math.log1p(x * x) + math.tanh(x) + (0.0 if math.isnan(x) else 1.0)
    return y + math.sqrt(abs(x)) + math.cos(x) ** 3 + np.nan * 0.0 if x > 100.0 else y + math.inf * 0.0


@njit("float64(float64[::1], float64[:, ::1], int64)", error_model="numpy")
def arrays(v, m, j):
    acc = 0.0
    for i in range(v.size):
        acc += v[i] * m[i, j] + float(int(v[i]))
        m[i, j] = acc
    return acc + m.size + v[P_X - P_BASE]


@njit("Tuple((int64, float64))(float64[::1])", error_model="numpy")
def pair(v):
    w = np.zeros(v.size + 2)
    for i in range(v.size):
        w[i + 1] = v[i] * 2.0
    return v.size, w[1] + w[v.size]
"""


def _both(tmp_path):
    ns = {}
    exec(compile(SNIPPETS, "<snippets>", "exec"), ns)
    mod = native.native_module(SNIPPETS, root=tmp_path)
    assert mod is not None
    return ns, mod


def _same_bits(a, b) -> bool:
    return np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float), equal_nan=True)


@pytest.mark.parametrize("entry", ["python", "packed"])
def test_every_snippet_gives_numbas_result_to_the_bit(tmp_path, monkeypatch, entry):
    """Through both ways of calling a library: its Python entry points (built with Python's headers) and the
    packed buffers of ctypes (a build without them)."""
    monkeypatch.setenv("HIERFLAT_JIT", "c")
    if entry == "packed":
        monkeypatch.setattr(native, "_python_flags", lambda: ())
    elif not native._python_flags():
        pytest.skip("Python's headers are not installed")
    py, c = _both(tmp_path)
    assert hasattr(c._lib, "hf_minmax__py") == (entry == "python")
    xs = [-3.7, -2.0, -1.0, -0.5, -0.0, 0.0, 1e-300, 0.3, 1.0, 2.5, 7.0, 123.4, math.inf, -math.inf, math.nan]
    for a in xs:
        for b in xs:
            assert _same_bits(py["minmax"](a, b), c.minmax(a, b)), (a, b)
        assert _same_bits(py["powers"](a), c.powers(a)), a
        assert _same_bits(py["functions"](a), c.functions(a)), a
        for n in (0, 1, 2, 5):
            assert _same_bits(py["loops"](a, n), c.loops(a, n)), (a, n)
    for a in xs:
        for b in xs:
            assert _same_bits(py["float_floors"](a, b), c.float_floors(a, b)), (a, b)
            assert _same_bits(py["constants_and_booleans"](a, b), c.constants_and_booleans(a, b)), (a, b)
    for a, b in ((2**40, 2**30), (-(2**62), 7), (3, -5)):
        assert py["wraps"](a, b) == c.wraps(a, b), (a, b)
    for a in [-(2**63), *range(-7, 8), 2**63 - 1]:
        for b in (-3, -2, -1, 0, 1, 2, 5):
            assert py["floors"](a, b) == c.floors(a, b), (a, b)
            assert _same_bits(py["truediv"](a, b), c.truediv(a, b)), (a, b)
    rng = np.random.default_rng(3)
    v, m = rng.normal(size=4) * 3, rng.normal(size=(4, 3))
    m1, m2 = m.copy(), m.copy()
    assert _same_bits(py["arrays"](v, m1, 2), c.arrays(v, m2, 2)) and _same_bits(m1, m2)
    assert py["pair"](v) == c.pair(v)


def test_the_c_text_is_strict_c99(tmp_path):
    import subprocess

    text, _, _ = c_module(SNIPPETS, key="k")
    src = tmp_path / "s.c"
    src.write_text(text)
    cmd = [find_compiler(), "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-Wno-unused-variable",
           "-Wno-unused-but-set-variable", "-Wno-unused-parameter", "-fsyntax-only", str(src)]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True)


@pytest.mark.parametrize(
    "body",
    [
        "    return sum([x for x in range(3)])",  # a comprehension
        "    return 1.0 if x in (1.0, 2.0) else 0.0",  # membership
        "    return math.frexp(x)[0]",  # a function outside the subset
        "    y = x\n    y = (1.0, 2.0)\n    return y[0]",  # a tuple local
        "    return x ** 2 ** 40",  # an integer power of integers
        "    return math.log(x, 2.0)",  # log with a base
        "    return x ** -2",  # numba raises at x = 0 (the engine's printer writes 1.0/(x*x))
        "    n = 3\n    return x ** n",  # a variable integer exponent (numba loops, and raises below zero)
        "    return x or 2.0",  # and/or of values: Python gives an operand, C 0 or 1
        "    return math.floor(x) * 2.0",  # numba's floor is an int64 (its sign of zero, its overflow)
    ],
)
def test_constructs_outside_the_subset_are_refused(body):
    src = f'import math\nfrom numba import njit\n\n\n@njit("float64(float64)")\ndef f(x):\n{body}\n'
    with pytest.raises(NativeUnsupported):
        c_module(src, key="k")


def test_reserved_names_are_refused():
    src = 'from numba import njit\n\n\n@njit("float64(float64)")\ndef f(x):\n    double = x\n    return double\n'
    with pytest.raises(NativeUnsupported, match="reserved"):
        c_module(src, key="k")


# --------------------------------------------------------------------------- the library in the cache
def _lib_path(tmp_path):
    (path,) = (tmp_path / "kernels" / "native").glob("hf_*.so")
    return path


def test_a_library_is_built_once_and_reused_without_translating(tmp_path, monkeypatch):
    monkeypatch.setenv("HIERFLAT_JIT", "c")
    src = SNIPPETS + "\n# variant: reuse\n"
    first = native.native_module(src, root=tmp_path)
    path = _lib_path(tmp_path)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    monkeypatch.setattr(native, "_LOADED", {})  # a new process, as far as the loader knows
    monkeypatch.setattr(native, "c_module", lambda *a, **k: pytest.fail("translated again"))
    again = native.native_module(src, root=tmp_path)
    assert again is not first and again.key == first.key and again.minmax(1.0, 2.0) == first.minmax(1.0, 2.0)


@pytest.mark.parametrize("tamper", ["garbage", "truncated", "another_loop", "group_writable"])
def test_a_tampered_library_is_refused_removed_and_rebuilt(tmp_path, monkeypatch, tamper):
    from hierflat._cache import CacheWarning

    monkeypatch.setenv("HIERFLAT_JIT", "c")
    src = SNIPPETS + f"\n# variant: {tamper}\n"
    native.native_module(src, root=tmp_path)
    path = _lib_path(tmp_path)

    def replace(data: bytes):  # (a new file in its place: this process still maps the old one)
        tmp = path.with_name("tampered")
        tmp.write_bytes(data)
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)

    if tamper == "garbage":
        replace(b"\x7fELF not really a library")
    elif tamper == "truncated":
        replace(path.read_bytes()[:2000])
    elif tamper == "another_loop":  # a valid library built for other source: it would compute another model
        other = tmp_path / "other"
        native.native_module(SNIPPETS + "\n# variant: other\n", root=other)
        replace(_lib_path(other).read_bytes())
    else:
        os.chmod(path, 0o620)
    monkeypatch.setattr(native, "_LOADED", {})
    with pytest.warns(CacheWarning, match="removed and rebuilt"):
        mod = native.native_module(src, root=tmp_path)
    ns = {}
    exec(compile(SNIPPETS, "<snippets>", "exec"), ns)
    assert _same_bits(mod.powers(1.3), ns["powers"](1.3))
    assert stat.S_IMODE(os.stat(_lib_path(tmp_path)).st_mode) == 0o600


def test_the_choice_of_compiler_path(tmp_path, monkeypatch):
    monkeypatch.setenv("HIERFLAT_JIT", "numba")
    assert native.native_module(SNIPPETS, root=tmp_path) is None
    monkeypatch.setenv("HIERFLAT_JIT", "fortran")
    with pytest.raises(ValueError, match="HIERFLAT_JIT must be one of"):
        native.jit_choice()
    # a compiler that fails: auto warns and leaves the loop to numba; c raises
    monkeypatch.setenv("CC", "false")
    monkeypatch.setattr(native, "_LOADED", {})
    src = SNIPPETS + "\n# variant: broken compiler\n"
    monkeypatch.setenv("HIERFLAT_JIT", "auto")
    with pytest.warns(native.NativeBuildWarning, match="compiled with numba instead"):
        assert native.native_module(src, root=tmp_path / "b") is None
    monkeypatch.setenv("HIERFLAT_JIT", "c")
    with pytest.raises(RuntimeError, match="could not be built as C"):
        native.native_module(src, root=tmp_path / "c")


def test_array_arguments_are_checked():
    mod = native.native_module(SNIPPETS + "\n# variant: arrays\n")
    with pytest.raises(TypeError, match="C-contiguous float64"):
        mod.arrays(np.arange(4), np.zeros((4, 3)), 0)  # integers
    with pytest.raises(TypeError, match="C-contiguous float64"):
        mod.arrays(np.zeros(8)[::2], np.zeros((4, 3)), 0)  # strided
    with pytest.raises(TypeError, match="C-contiguous float64"):
        mod.arrays(np.zeros(4), np.zeros(12), 0)  # a vector for a matrix
    with pytest.raises(TypeError, match="takes 3 arguments"):
        mod.arrays(np.zeros(4), np.zeros((4, 3)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert math.isfinite(mod.arrays(np.ones(4), np.ones((4, 3)), 1))


def test_a_refused_native_folder_or_a_blocked_path_means_an_in_memory_build(tmp_path, monkeypatch):
    from hierflat._cache import CacheWarning

    monkeypatch.setenv("HIERFLAT_JIT", "c")
    src = SNIPPETS + "\n# variant: folder\n"
    native.native_module(src, root=tmp_path)
    path = _lib_path(tmp_path)
    os.chmod(path.parent, 0o770)  # the native folder group-writable
    monkeypatch.setattr(native, "_LOADED", {})
    with pytest.warns(CacheWarning, match="writable by"):
        mod = native.native_module(src, root=tmp_path)
    assert mod.path == "<in memory>" and mod.floors(-7, 2) == (-7 // 2) * 1000 + (-7 % 2)
    os.chmod(path.parent, 0o700)
    os.unlink(path)
    path.mkdir()  # something that cannot be removed where the library belongs
    monkeypatch.setattr(native, "_LOADED", {})
    with pytest.warns(CacheWarning, match="cannot be removed"):
        mod = native.native_module(src, root=tmp_path)
    assert mod.path == "<in memory>" and mod.floors(-7, 2) == (-7 // 2) * 1000 + (-7 % 2)


def test_a_compiler_that_writes_junk_leaves_nothing_in_the_cache(tmp_path, monkeypatch):
    fake = tmp_path / "fakecc"
    fake.write_text(
        '#!/bin/sh\nfor a; do o=$a; done\nwhile [ $# -gt 0 ]; do [ "$1" = -o ] && echo junk > "$2"; shift; done\n'
    )
    os.chmod(fake, 0o755)
    monkeypatch.setenv("CC", str(fake))
    monkeypatch.setenv("HIERFLAT_JIT", "auto")
    monkeypatch.setattr(native, "_LOADED", {})
    with pytest.warns(native.NativeBuildWarning, match="compiled with numba instead"):
        assert native.native_module(SNIPPETS + "\n# variant: junk\n", root=tmp_path) is None
    assert not list((tmp_path / "kernels" / "native").glob("hf_*"))


def test_two_processes_building_one_loop_at_once_write_equal_libraries(tmp_path):
    import subprocess
    import sys

    script = (
        "import sys; sys.path.insert(0, sys.argv[2]); from test_native import SNIPPETS; "
        "from hierflat.sim.native import native_module; "
        "m = native_module(SNIPPETS + '\\n# variant: race\\n', root=sys.argv[1]); print(m.powers(1.1), m.path)"
    )
    env = dict(os.environ, HIERFLAT_JIT="c")
    here = os.path.dirname(os.path.abspath(__file__))
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", script, str(tmp_path), here],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert outs[0][0].split()[0] == outs[1][0].split()[0]
    assert "Warning" not in outs[0][1] + outs[1][1]
    # the bytes do not depend on where (or by whom) the library was built
    other = tmp_path / "other"
    subprocess.run([sys.executable, "-c", script, str(other), here], env=env, check=True, capture_output=True)
    assert _lib_path(tmp_path).read_bytes() == _lib_path(other).read_bytes()


def test_a_module_outside_the_subset_is_left_to_numba_with_a_warning_that_says_so(tmp_path, monkeypatch):
    src = 'import math\nfrom numba import njit\n\n\n@njit("float64(float64)")\ndef f(x):\n    return math.floor(x)\n'
    monkeypatch.setenv("HIERFLAT_JIT", "auto")
    with pytest.warns(native.NativeBuildWarning, match="leaves to numba .*math.floor"):
        assert native.native_module(src, root=tmp_path) is None
    monkeypatch.setenv("HIERFLAT_JIT", "c")
    with pytest.raises(RuntimeError, match="could not be built as C.*math.floor"):
        native.native_module(src, root=tmp_path)

"""The kernel cache is code, not data: private folders, verified sources, numba's files checked, corrupt entries healed.

Most tests use a tiny generated module (two ``@njit(cache=True)`` functions, a
fraction of a second to compile) and a populated cache root copied per test;
two tests go through ``hierflat.simulate(method="compiled")`` on a double
integrator.  Tests run as root in CI, and root ignores permission bits, so a
read-only cache is simulated at the one function that writes, and another
user's folder through the uid the checks compare with (``_cache._euid``); a
group-writable folder, a symbolic link, a file in the way and a planted
``.pyc`` or pickle are real.
"""

from __future__ import annotations

import errno
import hashlib
import importlib.util
import json
import os
import pickle
import shutil
import stat
import subprocess
import sys
import textwrap
import time
import warnings
from importlib._bootstrap_external import _code_to_timestamp_pyc
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from numba.core.dispatcher import Dispatcher

import hierflat
from hierflat import _cache
from hierflat._cache import CacheWarning, file_problem, folder_problem
from hierflat.controllers import TwoLevelController
from hierflat.engine import RunSpec, cache_dir, kernels_for, simulate_batch
from hierflat.linearization import feedback_linearize
from hierflat.planning import straight_line
from hierflat.simfunction import simulation_function
from hierflat.simulation import simulate
from hierflat.systems import ControlAffineSystem, LinearSystem

TINY = textwrap.dedent(
    """
    import numpy as np
    from numba import njit


    @njit(cache=True)
    def g(x):
        return 3.0 / x**2 + np.sin(x)


    @njit(cache=True)
    def f(a):
        out = np.empty_like(a)
        for i in range(a.size):
            out[i] = g(a[i])
        return out
    """
)
X = np.linspace(0.5, 3.0, 7)
KEY = hashlib.sha256(TINY.encode()).hexdigest()[:24]


@pytest.fixture(autouse=True)
def _fresh_process_memo(monkeypatch):
    """Each test loads modules afresh (the process memo would otherwise hand back an earlier one)."""
    monkeypatch.setattr(_cache, "_LOADED", {})


def _load(root, source=TINY):
    """Load ``source`` through the cache at ``root`` and call ``f``: (module, f(X), CacheWarning messages)."""
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        mod = _cache.load_module(source, root=root, memo=False)
        out = mod.f(X)
    return mod, out, [str(w.message) for w in rec if issubclass(w.category, CacheWarning)]


def _numba_file(root, func: str, ext: str) -> Path:
    (path,) = (Path(root) / "kernels" / "__pycache__").glob(f"hf_{KEY}.{func}-*.{ext}")
    return path


def _listing(root) -> dict[str, tuple[int, int]]:
    """Every file under ``root`` with its size and mtime (to show that nothing was written)."""
    return {
        str(p.relative_to(root)): (p.lstat().st_size, p.lstat().st_mtime_ns)
        for p in Path(root).rglob("*")
        if not p.is_dir() or p.is_symlink()
    }


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory):
    """A cache root holding TINY compiled by numba, and f(X) from the first (cold) load."""
    root = tmp_path_factory.mktemp("tiny") / "cache"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(_cache, "_LOADED", {})
        mod, ref, msgs = _load(root)
    assert msgs == []
    assert mod.f.stats.cache_misses and not mod.f.stats.cache_hits
    np.testing.assert_allclose(ref, 3.0 / X**2 + np.sin(X), rtol=1e-15)
    return root, ref


@pytest.fixture
def cache_copy(tiny_cache, tmp_path):
    """A private copy of the populated tiny cache (modes preserved), and the reference f(X)."""
    root, ref = tiny_cache
    dst = tmp_path / "cache"
    shutil.copytree(root, dst, symlinks=True)
    return dst, ref


def _assert_cache_heals(root, ref):
    """After a repair, the next load is clean and served from the disk cache."""
    mod, out, msgs = _load(root)
    assert msgs == []
    np.testing.assert_array_equal(out, ref)
    assert mod.f.stats.cache_hits and not mod.f.stats.cache_misses


# --------------------------------------------------------------------------- the checks themselves
def test_folder_and_file_checks_name_owner_mode_and_links(tmp_path):
    me = os.geteuid()
    d = tmp_path / "d"
    d.mkdir(mode=0o700)
    assert folder_problem(d, me) is None
    assert folder_problem(d, None) is None  # no POSIX owners: not checked
    assert "owned by uid" in folder_problem(d, me + 1) and f"not by you (uid {me + 1}" in folder_problem(d, me + 1)
    os.chmod(d, 0o770)
    assert folder_problem(d, me) == "is writable by its group or by others (mode 0770)"
    os.chmod(d, 0o757)
    assert "mode 0757" in folder_problem(d, me)
    os.chmod(d, 0o700)
    link = tmp_path / "link"
    link.symlink_to(d)
    assert "symbolic link" in folder_problem(link, me)
    assert folder_problem(link, me, follow_symlinks=True) is None  # a link of yours to a folder of yours (root)
    assert folder_problem(tmp_path / "missing", me) == "does not exist"
    f = tmp_path / "file"
    f.write_bytes(b"x")
    os.chmod(f, 0o600)
    assert folder_problem(f, me) == "is not a folder"
    assert file_problem(os.stat(f), me) is None
    assert "owned by uid" in file_problem(os.stat(f), me + 1)
    os.chmod(f, 0o620)
    assert "mode 0620" in file_problem(os.stat(f), me)
    assert file_problem(os.stat(d), me) == "is not a regular file"


def test_cache_folders_are_created_private_and_files_0600(tmp_path, monkeypatch):
    monkeypatch.setenv("HIERFLAT_CACHE_DIR", str(tmp_path / "a" / "b"))
    assert cache_dir() == tmp_path / "a" / "b" / "kernels"
    _, out, msgs = _load(None)  # root from $HIERFLAT_CACHE_DIR
    assert msgs == []
    for folder in (tmp_path / "a", tmp_path / "a" / "b", cache_dir(), cache_dir() / "__pycache__"):
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700, folder
    files = [p for p in (tmp_path / "a").rglob("*") if p.is_file()]
    assert {p.suffix for p in files} == {".py", ".nbi", ".nbc"}
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in files)
    assert (cache_dir() / f"hf_{KEY}.py").read_text() == TINY


def test_warm_load_is_served_by_numba_from_the_verified_folder(cache_copy):
    root, ref = cache_copy
    mod, out, msgs = _load(root)
    assert msgs == []
    np.testing.assert_array_equal(out, ref)
    assert mod.f.stats.cache_hits and not mod.f.stats.cache_misses
    assert Path(mod.f.stats.cache_path) == root / "kernels" / "__pycache__"
    assert mod.__file__ == str(root / "kernels" / f"hf_{KEY}.py")


def test_numba_cache_dir_does_not_redirect_the_kernels(cache_copy, tmp_path, monkeypatch):
    from numba.core import config

    root, ref = cache_copy
    elsewhere = tmp_path / "numba-elsewhere"
    monkeypatch.setattr(config, "CACHE_DIR", str(elsewhere))  # what NUMBA_CACHE_DIR sets
    mod, out, msgs = _load(root)
    assert msgs == [] and mod.f.stats.cache_hits
    np.testing.assert_array_equal(out, ref)
    assert not elsewhere.exists()


# --------------------------------------------------------------------------- corrupt entries heal
def test_garbage_source_file_is_named_rewritten_and_never_run(cache_copy):
    root, ref = cache_copy
    py = root / "kernels" / f"hf_{KEY}.py"
    py.write_bytes(b"\xff\xfe\x00 not python at all (\n")
    _, out, msgs = _load(root)
    assert len(msgs) == 1 and str(py) in msgs[0] and "corrupt" in msgs[0]
    np.testing.assert_array_equal(out, ref)
    assert py.read_text() == TINY and stat.S_IMODE(py.stat().st_mode) == 0o600
    _assert_cache_heals(root, ref)


def test_source_file_writable_by_others_is_replaced(cache_copy):
    root, ref = cache_copy
    py = root / "kernels" / f"hf_{KEY}.py"
    os.chmod(py, 0o666)
    _, out, msgs = _load(root)
    assert len(msgs) == 1 and str(py) in msgs[0] and "mode 0666" in msgs[0] and "rewritten" in msgs[0]
    np.testing.assert_array_equal(out, ref)
    assert stat.S_IMODE(py.stat().st_mode) == 0o600 and py.read_text() == TINY
    _assert_cache_heals(root, ref)


def test_no_home_folder_compiles_in_memory(tiny_cache, monkeypatch):
    _, ref = tiny_cache
    monkeypatch.delenv("HIERFLAT_CACHE_DIR", raising=False)

    def no_home():
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.setattr(Path, "home", staticmethod(no_home))
    _assert_in_memory_fallback(None, ref, "HIERFLAT_CACHE_DIR", "home directory")


@pytest.mark.parametrize("ext", ["nbi", "nbc"])
def test_truncated_numba_file_is_named_removed_and_rebuilt(cache_copy, ext):
    root, ref = cache_copy
    path = _numba_file(root, "f", ext)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    mod, out, msgs = _load(root)
    assert len(msgs) == 1, msgs
    assert str(path) in msgs[0] and "is corrupt" in msgs[0] and "rebuilt" in msgs[0]
    np.testing.assert_array_equal(out, ref)
    assert mod.f.stats.cache_misses  # f was compiled again (g still came from the cache)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    _assert_cache_heals(root, ref)


def test_a_module_with_every_numba_file_bad_gives_one_warning(cache_copy):
    # (a tampered folder has a bad file per function: 15 warnings per module before, each naming its file)
    root, ref = cache_copy
    paths = [_numba_file(root, name, "nbi") for name in ("f", "g")]
    for path in paths:
        path.write_bytes(b"garbage")
    mod, out, msgs = _load(root)
    assert len(msgs) == 1 and any(str(p) in msgs[0] for p in paths) and "without a warning of its own" in msgs[0]
    np.testing.assert_array_equal(out, ref)
    assert mod.f.stats.cache_misses and mod.g.stats.cache_misses  # (both rebuilt)
    _assert_cache_heals(root, ref)


# --------------------------------------------------------------------------- foreign code is not run
def test_planted_pyc_with_matching_mtime_and_size_is_never_run(cache_copy, tmp_path):
    root, ref = cache_copy
    py = root / "kernels" / f"hf_{KEY}.py"
    sentinel = tmp_path / "pwned"
    payload = compile(f"open({str(sentinel)!r}, 'w').close()\n", str(py), "exec")
    st = py.stat()
    pyc = Path(importlib.util.cache_from_source(str(py)))
    pyc.write_bytes(_code_to_timestamp_pyc(payload, st.st_mtime, st.st_size))
    os.chmod(pyc, 0o600)
    # the attack is live: a stock import of the cached file runs the planted bytecode
    spec = importlib.util.spec_from_file_location("planted_probe", py)
    spec.loader.exec_module(importlib.util.module_from_spec(spec))
    assert sentinel.exists()
    sentinel.unlink()

    mod, out, msgs = _load(root)
    assert not sentinel.exists()
    assert msgs == []  # the .pyc is not even looked at
    np.testing.assert_array_equal(out, ref)
    assert mod.f.stats.cache_hits


class _Payload:
    """Unpickling this creates ``path`` (a stand-in for arbitrary code)."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def _plant_pickle(path: Path, sentinel: Path) -> None:
    path.write_bytes(pickle.dumps(_Payload(str(sentinel))))
    with open(path, "rb") as fh:  # the payload is live: unpickling the planted index runs it
        pickle.load(fh).close()
    assert sentinel.exists()
    sentinel.unlink()


def test_planted_pickle_in_a_group_writable_folder_is_not_unpickled(cache_copy, tmp_path):
    root, ref = cache_copy
    shared = root / "kernels" / "__pycache__"
    os.chmod(shared, 0o2775)  # a "shared" folder: group-writable (setgid, as such folders are)
    sentinel = tmp_path / "pwned"
    _plant_pickle(_numba_file(root, "f", "nbi"), sentinel)
    before = _listing(root)
    mod, out, msgs = _load(root)
    assert not sentinel.exists()
    assert len(msgs) == 1, msgs
    assert str(shared) in msgs[0] and "writable by its group or by others (mode 2775)" in msgs[0]
    assert "chmod 700" in msgs[0] and "HIERFLAT_CACHE_DIR" in msgs[0] and "in memory" in msgs[0]
    np.testing.assert_array_equal(out, ref)
    assert not mod.f.stats.cache_hits
    assert _listing(root) == before  # nothing read as code, nothing written


def test_numba_file_writable_by_others_or_foreign_is_refused_removed_and_rebuilt(cache_copy, tmp_path):
    root, ref = cache_copy
    sentinel = tmp_path / "pwned"
    nbi = _numba_file(root, "f", "nbi")
    _plant_pickle(nbi, sentinel)
    os.chmod(nbi, 0o666)  # in a private folder, but the file itself is writable by anyone
    _, out, msgs = _load(root)
    assert not sentinel.exists()
    assert len(msgs) == 1 and str(nbi) in msgs[0] and "writable by its group or by others (mode 0666)" in msgs[0]
    assert "refused, not read" in msgs[0]
    np.testing.assert_array_equal(out, ref)
    assert stat.S_IMODE(nbi.stat().st_mode) == 0o600
    _assert_cache_heals(root, ref)


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a file to another user needs root")
def test_numba_file_owned_by_another_user_is_refused(cache_copy, tmp_path):
    root, ref = cache_copy
    sentinel = tmp_path / "pwned"
    nbc = _numba_file(root, "f", "nbc")
    _plant_pickle(nbc, sentinel)
    os.chmod(nbc, 0o600)
    os.chown(nbc, 4242, 4242)
    mod, out, msgs = _load(root)
    assert not sentinel.exists()
    assert len(msgs) == 1 and str(nbc) in msgs[0] and "owned by uid 4242" in msgs[0]
    np.testing.assert_array_equal(out, ref)
    assert nbc.stat().st_uid == os.geteuid()
    _assert_cache_heals(root, ref)


# --------------------------------------------------------------------------- unusable caches fall back
def _assert_in_memory_fallback(root, ref, *needles):
    before = _listing(root) if root is not None and Path(root).exists() else None
    mod, out, msgs = _load(root)
    assert len(msgs) == 1, msgs
    for needle in needles:
        assert needle in msgs[0], (needle, msgs[0])
    assert "in memory" in msgs[0] and "Fix:" in msgs[0]
    np.testing.assert_array_equal(out, ref)  # the same numbers as a run with a healthy cache
    assert not mod.f.stats.cache_hits
    if before is not None:
        assert _listing(root) == before
    return msgs[0]


def test_cache_owned_by_another_user_is_refused(cache_copy, tmp_path, monkeypatch):
    root, ref = cache_copy
    me = os.geteuid()
    monkeypatch.setattr(_cache, "_euid", lambda: me + 1)  # the files are now someone else's
    msg = _assert_in_memory_fallback(root, ref, str(root), f"owned by uid {me}", f"not by you (uid {me + 1}")
    assert "HIERFLAT_CACHE_DIR" in msg
    empty = tmp_path / "someone_elses"
    empty.mkdir(mode=0o700)
    _assert_in_memory_fallback(empty, ref, str(empty), "owned by uid")
    assert list(empty.iterdir()) == []  # nothing is created inside a refused folder


def test_symlinked_numba_folder_is_refused(cache_copy, tmp_path):
    root, ref = cache_copy
    pyc = root / "kernels" / "__pycache__"
    elsewhere = tmp_path / "elsewhere"
    pyc.rename(elsewhere)
    pyc.symlink_to(elsewhere)
    _assert_in_memory_fallback(root, ref, str(pyc), "symbolic link")


def test_read_only_cache_compiles_in_memory(cache_copy, monkeypatch):
    root, ref = cache_copy

    def read_only(path, data):
        raise OSError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(_cache, "_write_private", read_only)
    _assert_in_memory_fallback(root, ref, str(root / "kernels" / "__pycache__"), "not writable", "Read-only")


def test_uncreatable_cache_compiles_in_memory(tiny_cache, tmp_path):
    _, ref = tiny_cache
    blocker = tmp_path / "a_file"
    blocker.write_text("in the way")
    _assert_in_memory_fallback(blocker / "sub", ref, str(blocker / "sub"), "cannot be created")
    assert blocker.read_text() == "in the way"


# --------------------------------------------------------------------------- two processes at once
_WORKER = textwrap.dedent(
    """
    import json, sys, time, warnings
    import numpy as np
    from hierflat import _cache
    warnings.simplefilter("error", _cache.CacheWarning)
    root, go, sources = sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3])
    while time.time() < go:
        time.sleep(0.001)
    x = np.linspace(0.5, 3.0, 7)
    print(json.dumps([_cache.load_module(s, root=root).f(x).tolist() for s in sources]))
    """
)


def test_two_processes_compiling_the_same_kernels_do_not_corrupt_each_other(tmp_path):
    root = tmp_path / "shared"
    sources = [TINY.replace("3.0 / x**2", f"{c} / x**2") for c in ("3.0", "5.0", "7.0")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(hierflat.__file__).parents[1]), *sys.path]))
    go = time.time() + 4.0  # both start their first compile at this instant, once imported
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _WORKER, str(root), str(go), json.dumps(sources)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (_out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    a, b = (json.loads(o.strip().splitlines()[-1]) for o, _ in outs)
    assert a == b
    files = [p for p in root.rglob("*") if p.is_file()]
    assert not [p for p in files if ".tmp" in p.name or ".write-test" in p.name]
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in files)
    for src, res in zip(sources, a):  # what they left is a valid cache: clean loads, served from disk
        mod, out, msgs = _load(root, src)
        assert msgs == [] and mod.f.stats.cache_hits
        np.testing.assert_array_equal(out, np.array(res))


# --------------------------------------------------------------------------- through hierflat.simulate
SPAN = (0.0, 2.0)
X0 = [0.1, 0.0]


def _design():
    """A double integrator tracking a straight line: the smallest closed loop (a fresh design each call)."""
    p, v, u = sp.symbols("p v u", real=True)
    plant = ControlAffineSystem(states=[p, v], inputs=[u], f=[v, 0], g=[0, 1], outputs=[p], name="double integrator")
    sf = simulation_function(LinearSystem.brunovsky([2]), decay=1.0)
    return plant, TwoLevelController(feedback_linearize(plant), sf, straight_line([0.0], [1.0], *SPAN))


def _engine_runs():
    plant, ctl = _design()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        res = simulate(plant, ctl, X0, SPAN, method="compiled")
        bat = simulate_batch(plant, [RunSpec(ctl, X0), RunSpec(ctl, [0.0, 0.3])], SPAN)
    return plant, ctl, res, bat, [str(w.message) for w in rec if issubclass(w.category, CacheWarning)]


def _assert_same_runs(res, bat, ref):
    r_res, r_bat = ref
    assert res.status is r_res.status and res.status.value == "ok"
    np.testing.assert_array_equal(res.t, r_res.t)
    np.testing.assert_array_equal(res.x, r_res.x)
    assert res.rhs_evaluations == r_res.rhs_evaluations
    np.testing.assert_array_equal(bat.x_final, r_bat.x_final)
    np.testing.assert_array_equal(bat.max_output_error, r_bat.max_output_error)


@pytest.fixture(scope="module")
def engine_cache(tmp_path_factory):
    """A cache root populated by one cold compile of the double integrator's closed loop, and its results."""
    root = tmp_path_factory.mktemp("engine") / "cache"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HIERFLAT_CACHE_DIR", str(root))
        mp.setenv("HIERFLAT_JIT", "numba")  # (numba's cache; the C build's library: tests/unit/test_native.py)
        mp.setattr(_cache, "_LOADED", {})
        plant, ctl, res, bat, msgs = _engine_runs()
        compiled = {
            name: [tuple(map(str, sig)) for sig in disp.signatures]
            for name, disp in vars(kernels_for(ctl, plant).module).items()
            if isinstance(disp, Dispatcher)
        }
    assert msgs == []
    assert abs(res.x[-1, 0] - 1.0) < 0.05  # it tracked the line to p = 1
    return root, (res, bat), compiled


def test_cold_compile_builds_each_kernel_once(engine_cache):
    # a helper called with constant offsets is compiled per combination of their values unless its
    # signature is fixed, or all its call sites pass the same ones: one run loop serves single runs and
    # batches, and the law, the input map and the plant are compiled once, for the stages' offsets
    # (the kernels inlined at their one call site are not compiled on their own at all)
    *_, compiled = engine_cache
    assert len(compiled["_run"]) == 1 and len(compiled["_rhs"]) == 1 and len(compiled["_command"]) == 1
    for name, sigs in compiled.items():
        assert len(sigs) <= 1, (name, sigs)
    assert all("Literal" not in a for a in compiled["_run"][0])


def test_engine_warm_start_and_corrupt_entries_through_simulate(engine_cache, tmp_path, monkeypatch):
    src_root, ref, _ = engine_cache
    root = tmp_path / "cache"
    shutil.copytree(src_root, root)
    monkeypatch.setenv("HIERFLAT_CACHE_DIR", str(root))
    monkeypatch.setenv("HIERFLAT_JIT", "numba")
    plant, ctl, res, bat, msgs = _engine_runs()  # warm: everything from the verified cache
    assert msgs == []
    _assert_same_runs(res, bat, ref)
    mod = kernels_for(ctl, plant).module
    assert mod._run.stats.cache_hits and not mod._run.stats.cache_misses  # (single runs and batches)

    key = Path(mod.__file__).stem
    pyc = root / "kernels" / "__pycache__"
    for ext in ("nbi", "nbc"):  # the run loop's index, then (once that is rebuilt) its data file
        (path,) = pyc.glob(f"{key}._run-*.{ext}")
        path.write_bytes(path.read_bytes()[:100])
        monkeypatch.setattr(_cache, "_LOADED", {})
        plant, ctl = _design()
        with pytest.warns(CacheWarning) as rec:
            res = simulate(plant, ctl, X0, SPAN, method="compiled")
        msgs = [str(w.message) for w in rec if issubclass(w.category, CacheWarning)]
        assert len(msgs) == 1 and str(path) in msgs[0] and "is corrupt" in msgs[0], msgs
        np.testing.assert_array_equal(res.x, ref[0].x)
        assert res.rhs_evaluations == ref[0].rhs_evaluations
    monkeypatch.setattr(_cache, "_LOADED", {})
    _, _, res, bat, msgs = _engine_runs()  # rebuilt: clean again
    assert msgs == []
    _assert_same_runs(res, bat, ref)


@pytest.mark.parametrize("jit", ["numba", "c"])
def test_engine_without_a_usable_cache_gives_the_same_run(engine_cache, tmp_path, monkeypatch, jit):
    from hierflat.export import find_compiler

    if jit == "c" and find_compiler() is None:
        pytest.skip("no C compiler on this machine")
    _, (r_res, _), _ = engine_cache
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("HIERFLAT_CACHE_DIR", str(blocker / "cache"))
    monkeypatch.setenv("HIERFLAT_JIT", jit)
    plant, ctl = _design()
    with pytest.warns(CacheWarning, match="cannot be created") as rec:
        res = simulate(plant, ctl, X0, SPAN, method="compiled")
    assert len([w for w in rec if issubclass(w.category, CacheWarning)]) == 1
    assert res.status is r_res.status
    np.testing.assert_array_equal(res.x, r_res.x)
    assert res.rhs_evaluations == r_res.rhs_evaluations


# --------------------------------------------------------------------------- generated sources
SKEY = "ab" * 32
HEAD = f"# hierflat source key: {SKEY}\n"


def _source_via_record(root, key=SKEY, text=TINY, load=True):
    """generated_source at ``root`` (and the module loaded from it, as the engine does).

    Returns (the source, how many times it was built, CacheWarning messages).
    """
    built = []

    def build():
        built.append(1)
        return text

    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        src = _cache.generated_source(key, build, root=root)
        if load:
            np.testing.assert_allclose(_cache.load_module(src, root=root, memo=False).f(X), 3.0 / X**2 + np.sin(X))
    return src, len(built), [str(w.message) for w in rec if issubclass(w.category, CacheWarning)]


def _module_file(root, source) -> Path:
    return Path(root) / "kernels" / f"hf_{hashlib.sha256(source.encode()).hexdigest()[:24]}.py"


def test_a_recorded_source_is_not_generated_again(tmp_path):
    root = tmp_path / "cache"
    assert _source_via_record(root) == (HEAD + TINY, 1, [])  # first: built (with its key line), recorded
    record = root / "kernels" / "sources" / SKEY
    assert stat.S_IMODE(record.stat().st_mode) == 0o600
    assert _source_via_record(root) == (HEAD + TINY, 0, [])  # then: read back from the module file
    # a record whose module file is gone (or was never written): generated again, silently
    _module_file(root, HEAD + TINY).unlink()
    assert _source_via_record(root) == (HEAD + TINY, 1, [])


@pytest.mark.parametrize("tamper", ["garbage", "path", "writable"])
def test_a_tampered_source_record_is_named_and_the_source_generated_again(tmp_path, tamper):
    root = tmp_path / "cache"
    _source_via_record(root)
    record = root / "kernels" / "sources" / SKEY
    if tamper == "garbage":
        record.write_bytes(b"\x00\xff not a hash")
    elif tamper == "path":  # a record naming a file outside the cache is never followed
        record.write_text("../../../../etc/passwd")
    else:
        record.chmod(0o666)
    src, built, msgs = _source_via_record(root)
    assert (src, built) == (HEAD + TINY, 1)
    assert len(msgs) == 1 and str(record) in msgs[0] and "generated again" in msgs[0], msgs


def test_a_record_naming_another_structures_module_is_refused(tmp_path):
    # the module file is intact and hashes to what the record says, but it is another structure's code:
    # running it would integrate another model (and index its buffers with the wrong offsets)
    root = tmp_path / "cache"
    other_key = "cd" * 32
    other = TINY.replace("3.0 / x", "5.0 / x")
    _source_via_record(root)
    _source_via_record(root, key=other_key, text=other, load=False)
    _cache.load_module(f"# hierflat source key: {other_key}\n" + other, root=root, memo=False)
    record = root / "kernels" / "sources" / SKEY
    record.write_bytes((root / "kernels" / "sources" / other_key).read_bytes())
    src, built, msgs = _source_via_record(root)
    assert (src, built) == (HEAD + TINY, 1)
    assert len(msgs) == 1 and str(record) in msgs[0] and "another structure" in msgs[0], msgs


def test_a_modified_module_file_is_named_once_and_never_run(tmp_path):
    root = tmp_path / "cache"
    _source_via_record(root)
    path = _module_file(root, HEAD + TINY)
    planted = tmp_path / "planted"
    path.write_text(HEAD + f"import pathlib\npathlib.Path({str(planted)!r}).write_text('ran')\n" + TINY)
    src, built, msgs = _source_via_record(root)
    assert (src, built) == (HEAD + TINY, 1)
    assert len(msgs) == 1 and str(path) in msgs[0] and "corrupt cached kernel" in msgs[0], msgs
    assert not planted.exists()


def test_source_keys_are_checked(tmp_path):
    with pytest.raises(ValueError, match="hex digits"):
        _cache.generated_source("../x", lambda: TINY, root=tmp_path)


def test_the_engine_reads_its_source_back_unchanged(engine_cache, monkeypatch):
    # a warm start takes the closed loop's source from the record instead of generating it
    from hierflat.sim import kernels as kernels_mod

    root, _, _ = engine_cache
    monkeypatch.setenv("HIERFLAT_CACHE_DIR", str(root))
    plant, ctl = _design()
    fresh = kernels_mod._module_source(
        ctl.linearization,
        plant,
        kernels_mod._description(ctl),
        ctl.simulation_function.abstraction.p,
        kernels_mod.check_integrator("tsit5"),
    )[0]

    def refuse(*args, **kwargs):
        raise AssertionError("the source was generated again")

    monkeypatch.setattr(kernels_mod, "_module_source", refuse)
    source = kernels_for(ctl, plant).source
    head, rest = source.split("\n", 1)
    assert head.startswith("# hierflat source key: ") and rest == fresh


def test_the_test_session_has_a_private_kernel_cache_its_workers_share():
    """conftest: a fresh 0700 folder per session, the same one in every pytest-xdist worker."""
    if os.environ.get("HIERFLAT_TEST_CACHE_DIR"):
        pytest.skip("HIERFLAT_TEST_CACHE_DIR names a folder to reuse")
    d = os.environ["HIERFLAT_CACHE_DIR"]
    assert d == os.environ["HIERFLAT_TEST_SESSION_CACHE"]
    assert os.path.basename(d).startswith("hierflat-test-cache-")
    assert stat.S_IMODE(os.stat(d).st_mode) == 0o700 and os.stat(d).st_uid == os.getuid()


_DIGEST_PROBE = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from hierflat.sim import kernels
    if sys.argv[1] == "edit":  # the package is changed on disk while this process runs (an upgrade)
        p = Path(kernels.__file__)
        p.write_text(p.read_text() + "\\n# changed after import\\n")
    print(kernels._generator_digest())
    """
)


def test_generator_digest_is_of_the_code_imported_not_of_the_files_on_disk_later(tmp_path):
    # a process that outlives an upgrade must key its kernels by the generator it runs; reading the
    # files when a key is first needed filed the old generator's text under the new one's key
    shutil.copytree(Path(hierflat.__file__).parent, tmp_path / "hierflat", ignore=shutil.ignore_patterns("__pycache__"))
    env = dict(os.environ, PYTHONPATH=str(tmp_path), PYTHONDONTWRITEBYTECODE="1")

    def digest(mode: str) -> str:
        out = subprocess.run([sys.executable, "-c", _DIGEST_PROBE, mode], env=env, cwd=tmp_path, check=True,
                             capture_output=True, text=True)  # fmt: skip
        return out.stdout.strip().splitlines()[-1]

    before = digest("keep")
    assert digest("edit") == before  # edited after import: still the digest of the code it runs
    assert digest("keep") != before  # a new process runs the edited code: a new key


def test_a_module_without_a_readable_file_is_never_shared_through_the_cache(tmp_path):
    # (a frozen application or an archive: importing hierflat must not fail, and such a generator's kernels
    # get a key of this process only, never another process's stale text)
    from hierflat._provenance import import_digest

    f = tmp_path / "m.py"
    f.write_text("x = 1\n")
    assert import_digest(str(f)) == import_digest(str(f)) == hashlib.sha256(b"x = 1\n").hexdigest()
    gone = [import_digest(str(tmp_path / "missing.py")), import_digest(None)]
    assert all(g.startswith("unreadable-") for g in gone) and gone[0] != gone[1] != import_digest(None)

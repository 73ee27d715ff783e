"""The compiled engine's C path: the generated closed loop built by the system's C compiler.

numba compiles a closed loop in 10 to 15 s and, in a new process, needs about
half a second before the first cached run (its import, then its typing and
target registries).  Where a C compiler is installed (``$CC``, ``cc``,
``gcc`` or ``clang``), the engine instead translates the same generated module
into C (:mod:`hierflat.sim.emit_native`), builds it once as a shared library
(about two seconds at -O3) and calls it through :mod:`ctypes`: through entry
points that parse their Python arguments themselves (buffer protocol, the
GIL released around the call) where Python's headers are installed, through
packed argument buffers otherwise.  The two builds run the same operations in
the same order and give the same bits; the tests compare them.

The choice is ``$HIERFLAT_JIT``: ``auto`` (the default: C where a compiler
builds it, numba otherwise), ``c`` (C or an error) or ``numba``.

The library is kept in the kernel cache under the cache's rules
(:func:`hierflat._cache.cached_library`): a private folder, files written 0600
through a temporary file, a library opened only if the opened file is a
regular file of this user, not writable by others, with the SHA-256 recorded
at its build, and used only if it holds the key it was asked for
(``hf_source_key``); otherwise it is named, removed and rebuilt.  Its key
covers the module's text, the compiler and its version, the flags, the CPU
(where the build is tuned to it), the translator and Python's ABI.
"""

from __future__ import annotations

import array
import ctypes
import functools
import hashlib
import os
import subprocess
import sys
import sysconfig
import threading
import warnings
from pathlib import Path

import numpy as np

from .._cache import CacheRefused, cached_library
from .._provenance import import_digest
from ..errors import NativeBuildWarning
from . import emit_native
from .emit_native import NativeUnsupported, c_module, interface_from_json

__all__ = ["NativeModule", "native_module", "jit_choice", "NativeBuildWarning", "C_BUILD_FLAGS"]

SOURCE_DIGEST = import_digest(__file__)

#: The compiler flags of a closed loop's library: IEEE arithmetic as numba's (no contraction into fused
#: multiply-adds, no fast-math), position-independent, its exported functions inlined into each other
#: (``-fno-semantic-interposition``: nothing replaces them).  Measured on the paper's two-level loop against
#: numba's build in one process: -O2 took 1.11x numba's time, -O3 1.0x, -O3 with ``-march=native`` 0.90x.
C_BUILD_FLAGS = ("-std=c99", "-O3", "-fPIC", "-shared", "-fno-semantic-interposition", "-ffp-contract=off",
                 "-fno-fast-math", "-fno-math-errno", "-frounding-math", "-fwrapv")  # fmt: skip
#: (``-frounding-math``: a math function of a constant, tanh(0.7), is computed at run time by the C
#: library as numba's is, not folded by the compiler's own correctly rounded arithmetic, which can differ
#: in the last bit; ``-fwrapv``: int64 arithmetic wraps, as numba's does, instead of being undefined.  Both
#: measured free on the paper's loop.)

#: Tuned to this CPU (as numba compiles), where the CPU is known: its model and features are then part of
#: the library's key, so a cache folder shared by different machines never hands one another's library.
NATIVE_FLAGS = ("-march=native",)

#: What $HIERFLAT_JIT may say.
JIT_CHOICES = ("auto", "c", "numba")

_LOCK = threading.Lock()
_LOADED: dict[str, NativeModule] = {}  # libraries of this process by key (results never depend on it)


def jit_choice() -> str:
    """``$HIERFLAT_JIT`` (``auto``, ``c`` or ``numba``; default ``auto``), checked."""
    value = os.environ.get("HIERFLAT_JIT")
    if value is None:  # (the common case, read on every run)
        return "auto"
    value = value.strip().lower() or "auto"
    if value not in JIT_CHOICES:
        raise ValueError(
            f"HIERFLAT_JIT must be one of {list(JIT_CHOICES)}, got {value!r}: 'auto' builds the closed loop with "
            f"the C compiler where one is installed and with numba otherwise"
        )
    return value


@functools.cache
def _compiler_identity(cc: str) -> str:
    """The compiler's path and its ``--version`` banner (part of every library's key)."""
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        banner = (out.stdout or out.stderr).strip()
    except (OSError, subprocess.SubprocessError) as exc:
        banner = f"unavailable: {exc}"
    return f"{cc}\n{banner}"


class NativeModule:
    """A closed loop's library: its module constants and functions, called like the numba module's.

    ``module.NAME`` is a constant of the generated module; ``module._run(...)``
    (and every other function) takes the numba function's arguments: arrays
    are C-contiguous float64 (checked), offsets integers, times floats.
    """

    def __init__(self, lib: ctypes.CDLL, path: str, sigs: dict, consts: dict, key: str):
        self._lib, self.path, self._sigs, self.key = lib, path, sigs, key
        self.__dict__.update(consts)

    def __getattr__(self, name: str):
        sigs = self.__dict__.get("_sigs", {})
        if name not in sigs:
            raise AttributeError(name)
        fn = self.__dict__[name] = self._wrap(sigs[name])  # (found there, not here, from now on)
        return fn

    def _wrap(self, sig):
        try:  # the entry point that parses its arguments itself (a build with Python's headers)
            entry = ctypes.PYFUNCTYPE(ctypes.py_object, ctypes.py_object)((f"hf_{sig.name}__py", self._lib))
        except AttributeError:
            return self._wrap_packed(sig)

        def call(*args):
            return entry(args)

        call.__name__ = sig.name
        return call

    def _wrap_packed(self, sig):
        cfn = getattr(self._lib, f"hf_{sig.name}__packed")
        cfn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]  # (addresses of array.array buffers)
        cfn.restype = None
        kinds = [k for _, k in sig.params]
        tuple_kinds = sig.returns[6:].split(",") if sig.returns.startswith("tuple:") else None
        n_ret = len(tuple_kinds) if tuple_kinds is not None else 1
        returns = sig.returns
        name = sig.name
        zeros = [0.0] * n_ret

        def ret_int(ret):  # (an int64 returned in the bits of ret[0])
            return int.from_bytes(ret.tobytes()[:8], sys.byteorder, signed=True)

        address, from_buffer, f64, buffer = ctypes.addressof, ctypes.c_char.from_buffer, np.float64, array.array

        def call(*args):
            if len(args) != len(kinds):
                raise TypeError(f"{name}() takes {len(kinds)} arguments ({len(args)} given)")
            ints, dbls = [], []
            for a, kind in zip(args, kinds):
                if kind == "d":
                    dbls.append(float(a))
                elif kind == "i":
                    ints.append(int(a))
                else:
                    nd = 1 if kind == "a1" else 2
                    if not (type(a) is np.ndarray and a.dtype == f64 and a.ndim == nd and a.flags.c_contiguous):
                        raise TypeError(
                            f"{name}(): array arguments must be writable C-contiguous float64 arrays of {nd} "
                            f"dimension(s); got {type(a).__name__} {getattr(a, 'dtype', '')} "
                            f"{getattr(a, 'shape', '')}"
                        )
                    if a.size == 0:
                        ints.append(0)  # (an empty array is never read or written)
                    else:
                        try:
                            ints.append(address(from_buffer(a)))  # (writable ones only: numba's rule too)
                        except TypeError:
                            raise TypeError(
                                f"{name}(): array arguments must be writable C-contiguous float64 arrays; "
                                f"got a read-only one of shape {a.shape}"
                            ) from None
                    ints.extend(a.shape)
            # (array.array: a packed buffer from a list in a microsecond, where a ctypes array takes eight;
            # the arrays stay referenced by args for the whole call, and the GIL is released during it)
            ia, da, ret = buffer("q", ints or [0]), buffer("d", dbls or [0.0]), buffer("d", zeros)
            cfn(ia.buffer_info()[0], da.buffer_info()[0], ret.buffer_info()[0])
            if tuple_kinds is None:
                return ret_int(ret) if returns == "i" else ret[0] if returns == "d" else None
            return tuple(int(v) if k == "i" else v for v, k in zip(ret, tuple_kinds))

        call.__name__ = name
        return call


def _warn(message: str) -> None:
    warnings.warn(NativeBuildWarning(message), stacklevel=4)


def _string(lib: ctypes.CDLL, symbol: str) -> str | None:
    """The NUL-terminated ASCII string a library holds as ``const char symbol[]`` (None if it has none)."""
    try:
        first = ctypes.c_char.in_dll(lib, symbol)  # (an array of char: its first one)
        return ctypes.string_at(ctypes.addressof(first)).decode("ascii")
    except (ValueError, UnicodeDecodeError):
        return None


@functools.cache
def _python_flags() -> tuple[str, ...]:
    """Flags that build the Python entry points (``-DHF_PYTHON`` and Python's headers), or none without them."""
    include = sysconfig.get_paths().get("include")
    if not include or not os.path.exists(os.path.join(include, "Python.h")):
        return ()
    extra = ("-undefined", "dynamic_lookup") if sys.platform == "darwin" else ()
    return ("-DHF_PYTHON", f"-I{include}", *extra)


@functools.cache
def _cpu_identity() -> str | None:
    """The CPU's model and features from /proc/cpuinfo (its first processor), or None where unknown."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            block = f.read().split("\n\n", 1)[0]
    except OSError:
        return None
    keep = [ln for ln in block.splitlines() if ln.split(":", 1)[0].strip() in _CPU_FIELDS]
    return "\n".join(keep) if keep else None


_CPU_FIELDS = ("vendor_id", "cpu family", "model", "model name", "flags", "Features", "CPU implementer",
               "CPU architecture", "CPU variant", "CPU part")  # fmt: skip


def _tuning_flags() -> tuple[str, ...]:
    return NATIVE_FLAGS if _cpu_identity() is not None else ()


def _build(cc: str, text: str, folder: Path) -> Path:
    """Build ``text`` as ``folder/loop.so`` (``folder`` private and this process's own).

    The compiler runs in ``folder`` on the relative name ``loop.c``, so the library's bytes do not depend
    on where it was built: two processes building one closed loop at once write equal files.
    """
    (folder / "loop.c").write_text(text)
    py, tune = _python_flags(), _tuning_flags()
    # (without the CPU's tuning, then without Python's entry points, where a compiler refuses them)
    for extra in dict.fromkeys((py + tune, py, tune, ())):
        cmd = [cc, *C_BUILD_FLAGS, *extra, "loop.c", "-o", "loop.so", "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=folder)
        if proc.returncode == 0:
            return folder / "loop.so"
    raise RuntimeError(f"{' '.join(cmd[:1] + list(C_BUILD_FLAGS))} failed: {proc.stderr.strip()[:1500]}")


def native_module(source: str, *, compiler: str | None = None, root=None) -> NativeModule | None:
    """The closed loop generated as ``source`` (numba's module text), built as C; None to use numba instead.

    None where the C path cannot be used: quietly where no compiler is
    installed (or ``$HIERFLAT_JIT`` is ``numba``), with a
    :class:`NativeBuildWarning` saying why otherwise.  With ``$HIERFLAT_JIT=c``
    a failure raises instead.  A library built before (for the same module,
    compiler, flags and translator) is loaded from the kernel cache without
    translating anything: it records its own interface.
    """
    choice = jit_choice()
    if choice == "numba":
        return None
    from ..export.c import find_compiler

    cc = find_compiler(compiler)
    if cc is None:
        if choice == "c":
            raise RuntimeError("HIERFLAT_JIT=c, but no C compiler was found: install gcc or clang, or set $CC")
        return None
    try:
        skey = hashlib.sha256(source.encode("utf-8")).hexdigest()
        ident = "\n".join(
            [
                skey,
                _compiler_identity(cc),
                " ".join(C_BUILD_FLAGS + _python_flags() + _tuning_flags()),
                str(_cpu_identity()),
                SOURCE_DIGEST,
                emit_native.SOURCE_DIGEST,
                sys.version,
                str(sysconfig.get_config_var("SOABI")),
            ]
        )
        key = hashlib.sha256(ident.encode("utf-8")).hexdigest()[:32]
        with _LOCK:
            hit = _LOADED.get(key)
            if hit is None:
                lib, path = cached_library(
                    key,
                    lambda folder: _build(cc, c_module(source, key=key)[0], folder),
                    lambda lib: _string(lib, "hf_source_key") == key,
                    root=root,
                    what=f"the compiler {cc}",
                )
                sigs, consts = interface_from_json(_string(lib, "hf_interface") or "")
                hit = _LOADED[key] = NativeModule(lib, path, sigs, consts, key)
            return hit
    except (
        NativeUnsupported,
        RuntimeError,
        OSError,
        ValueError,
        KeyError,
        subprocess.SubprocessError,
        CacheRefused,
    ) as exc:
        if choice == "c":
            raise RuntimeError(f"HIERFLAT_JIT=c, but the closed loop could not be built as C: {exc}") from None
        if isinstance(exc, NativeUnsupported):  # (by design: what the C build would not compute as numba does)
            _warn(
                f"this closed loop's generated code uses something the C build leaves to numba ({exc}); it is "
                f"compiled with numba instead (same results, a slower first run). Set HIERFLAT_JIT=numba to "
                f"skip the attempt"
            )
        else:
            _warn(
                f"hierflat could not build this closed loop with the C compiler {cc} ({exc}); it is compiled with "
                f"numba instead (same results, a slower first run). Fix: set HIERFLAT_JIT=numba to skip the C "
                f"compiler, or $CC to a working one; please report the message if the compiler works"
            )
        return None

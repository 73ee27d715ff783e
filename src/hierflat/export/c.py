"""Export a designed hierarchy as self-contained C99, built and checked against the Python controller.

:func:`export_c` writes ``NAME.h``, ``NAME.c`` (only ``math.h``, no allocation,
no mutable globals, reentrant), a ``Makefile``, a ``CMakeLists.txt`` and a
``README.md`` with the call sequence and every array entry.  When a C compiler
is found it then builds the code and checks it, as every generated code in
hierflat is checked:

* each function generated from the model's expressions (T, the input map, the
  singular set's factors, an input transformation) against a 30-digit
  evaluation of those expressions (:meth:`hierflat.codegen.CFunction.check`);
* ``NAME_output`` and ``NAME_derivative`` against the Python controller at
  random states and times, to :data:`EQUAL_RTOL` (a double build) — and a
  float build's error against double is measured and recorded.

:class:`CLibrary` loads a build through :mod:`ctypes` (tests, software in the
loop, users' own scripts).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..codegen import CodeCheck, compile_exprs
from ..errors import SingularityError
from ..sim.emit_c import RETURN_CODES, CController, c_controller, check_c_name
from ..sim.plant_loop import PlantLoop

__all__ = ["export_c", "CExport", "CLibrary", "ExportCheck", "build_c", "EQUAL_RTOL", "C_FLAGS", "find_compiler"]

#: ``NAME_output`` and ``NAME_derivative`` of a double build equal the Python controller to this relative error
#: (‖C − Python‖∞ ≤ EQUAL_RTOL · ‖Python‖∞ per vector): both evaluate the same expressions in double precision,
#: in a different order, so they agree to a few hundred roundings of the largest term.
EQUAL_RTOL = 1e-12

#: The flags every build uses: strict C99, every warning an error.
C_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2")

#: Random states of the check.
CHECK_STATES = 64


def find_compiler(compiler: str | None = None) -> str | None:
    """The C compiler to use: ``compiler``, else ``$CC``, else ``cc``/``gcc``/``clang`` on the PATH (or None)."""
    for cand in (compiler, os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def build_c(directory, name: str, *, compiler: str | None = None, defines=(), out: Path | None = None) -> Path:
    """Compile ``directory/NAME.c`` into a shared library (``lib NAME .so``) with :data:`C_FLAGS`.

    Raises
    ------
    FileNotFoundError
        If no C compiler is found (set ``$CC`` or install gcc).
    RuntimeError
        If the compiler rejects the code; the message holds its output.
    """
    cc = find_compiler(compiler)
    if cc is None:
        raise FileNotFoundError("no C compiler found: install gcc or clang, or set $CC to one")
    directory = Path(directory)
    out = Path(out) if out is not None else directory / f"lib{name}.so"
    cmd = [cc, *C_FLAGS, "-fPIC", "-shared", *[f"-D{d}" for d in defines], str(directory / f"{name}.c"),
           "-o", str(out), "-lm"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(
            f"the C compiler rejected the export ({' '.join(cmd)}):\n{proc.stderr.strip()[:4000]}\n"
            f"This is a bug in hierflat's C export; please report it with the model"
        )
    return out


class CLibrary:
    """A built export loaded through :mod:`ctypes`: ``init``, ``output``, ``derivative``, ``step``.

    Each method checks its arguments' sizes and returns the C function's code with the arrays it wrote
    (see :data:`hierflat.sim.emit_c.RETURN_CODES`).
    """

    def __init__(self, path, name: str, nx: int, nw: int, nc: int, precision: str = "double"):
        self.path, self.name, self.nx, self.nw, self.nc = Path(path), name, nx, nw, nc
        self.precision = precision
        self._lib = ctypes.CDLL(str(self.path))
        self._real = ctypes.c_double if precision == "double" else ctypes.c_float
        self._dtype = np.float64 if precision == "double" else np.float32
        ptr = ctypes.POINTER(self._real)
        r = self._real
        self._fn = {}
        for fn, args in (("init", [ptr, ptr]), ("output", [r, ptr, ptr, ptr]), ("derivative", [r, ptr, ptr, ptr]),
                         ("step", [r, r, ptr, ptr, ptr])):  # fmt: skip
            f = getattr(self._lib, f"{name}_{fn}")
            f.argtypes, f.restype = args, ctypes.c_int
            self._fn[fn] = f

    def kernel(self, fname: str, n_args: int):
        """A generated kernel of a ``NAME_CHECK_KERNELS`` build, as a function of float arrays."""
        f = getattr(self._lib, fname)
        ptr = ctypes.POINTER(self._real)
        f.argtypes, f.restype = [ptr] * (n_args + 1), ctypes.c_int
        return f

    def _arr(self, a, size: int, what: str) -> np.ndarray:
        out = np.ascontiguousarray(np.asarray(a, dtype=float).ravel(), dtype=self._dtype)
        if out.size != size:
            raise ValueError(f"{self.name}: {what} must have {size} entries, got {out.size}")
        return out

    def _p(self, a: np.ndarray):
        return a.ctypes.data_as(ctypes.POINTER(self._real))

    def _state(self, c) -> np.ndarray:
        """The controller state as the C reads it (one spare entry: a valid pointer when NC = 0)."""
        out = np.zeros(self.nc + 1, dtype=self._dtype)
        out[: self.nc] = self._arr(c, self.nc, "c")
        return out

    def init(self, x0) -> tuple[int, np.ndarray]:
        """``(code, c)`` from ``NAME_init(x0, c)``."""
        x = self._arr(x0, self.nx, "x0")
        c = np.zeros(self.nc + 1, dtype=self._dtype)
        code = self._fn["init"](self._p(x), self._p(c))
        return int(code), c[: self.nc].astype(float)

    def output(self, t: float, x, c) -> tuple[int, np.ndarray]:
        """``(code, w)`` from ``NAME_output`` (w NaN where the code is nonzero: the C leaves it untouched)."""
        xs, cs = self._arr(x, self.nx, "x"), self._state(c)
        w = np.full(self.nw, np.nan, dtype=self._dtype)
        code = self._fn["output"](float(t), self._p(xs), self._p(cs), self._p(w))
        return int(code), w.astype(float)

    def derivative(self, t: float, x, c) -> tuple[int, np.ndarray]:
        """``(code, dc)`` from ``NAME_derivative``."""
        xs, cs = self._arr(x, self.nx, "x"), self._state(c)
        dc = np.full(self.nc + 1, np.nan, dtype=self._dtype)
        code = self._fn["derivative"](float(t), self._p(xs), self._p(cs), self._p(dc))
        return int(code), dc[: self.nc].astype(float)

    def step(self, t: float, dt: float, x, c) -> tuple[int, np.ndarray, np.ndarray]:
        """``(code, w, c advanced)`` from ``NAME_step`` (``c`` itself is not changed)."""
        xs = self._arr(x, self.nx, "x")
        cs = self._state(c)
        w = np.full(self.nw, np.nan, dtype=self._dtype)
        code = self._fn["step"](float(t), float(dt), self._p(xs), self._p(cs), self._p(w))
        return int(code), w.astype(float), cs[: self.nc].astype(float)


@dataclass(frozen=True)
class ExportCheck:
    """What the export's check compared (see the module documentation).

    Attributes
    ----------
    name : str
        The export's name.
    kernels : tuple of CodeCheck
        Each generated kernel against its expressions.
    states : int
        Random (t, x, c) compared with the Python controller.
    singular_agree : int
        Of those, how many were singular for both (the C returned 1 where Python raised SingularityError).
    output_error, derivative_error : float
        Largest ‖C − Python‖∞ / ‖Python‖∞ of ``NAME_output`` and ``NAME_derivative``.
    float_error : float or None
        For a float export: largest relative error of its output against the double build.
    undefined : int
        Random states outside the model's domain (Python cannot evaluate it; the C returned 4 there).
    float_failed : int
        States where the float build returned nonzero and the double build did not.
    """

    name: str
    kernels: tuple[CodeCheck, ...]
    states: int
    singular_agree: int
    output_error: float
    derivative_error: float
    float_error: float | None = None
    undefined: int = 0
    float_failed: int = 0

    def __str__(self) -> str:
        lines = [str(k) for k in self.kernels]
        lines.append(
            f"{self.name}_output / {self.name}_derivative equal the Python controller at {self.states} random states "
            f"(largest relative error {self.output_error:.1e} / {self.derivative_error:.1e} <= {EQUAL_RTOL:.0e}; "
            f"{self.singular_agree} singular for both"
            + (f", {self.undefined} outside the model's domain for both" if self.undefined else "")
            + ")"
        )
        if self.float_error is not None:
            lines.append(
                f"float build: largest relative error of {self.name}_output against double {self.float_error:.1e}"
                + (f"; it failed at {self.float_failed} states where double works" if self.float_failed else "")
            )
        return "\n".join(lines)


@dataclass(frozen=True)
class CExport:
    """An exported controller: where its files are, what its arrays mean, and its check.

    Attributes
    ----------
    directory : Path
    name, precision : str
    files : tuple of Path
    code : CController
        The generated text and the names of the arrays.
    check : ExportCheck or None
        None when the export was not checked (``check=False``, or no C compiler: see ``note``).
    note : str
    """

    directory: Path
    name: str
    precision: str
    files: tuple[Path, ...]
    code: CController = field(repr=False)
    check: ExportCheck | None
    note: str = ""
    controller: object = field(default=None, repr=False, compare=False)

    @property
    def nx(self) -> int:
        return len(self.code.state_names)

    @property
    def nw(self) -> int:
        return len(self.code.input_names)

    @property
    def nc(self) -> int:
        return len(self.code.controller_state_names)

    def build(self, *, compiler: str | None = None, out=None) -> CLibrary:
        """Build the export as a shared library and load it (:class:`CLibrary`).

        It is built from this export's own text (never from whatever the folder holds now: another export
        may have replaced the files), in ``.build/<hash>/`` of the export's folder, the hash of that text:
        a process loads a shared library once per path, so another design must not reuse this one's.
        """
        digest = hashlib.sha256((self.code.source + "\0" + self.code.header).encode()).hexdigest()[:16]
        src = self.directory / ".build" / digest
        src.mkdir(parents=True, exist_ok=True)
        (src / f"{self.name}.c").write_text(self.code.source)
        (src / f"{self.name}.h").write_text(self.code.header)
        path = build_c(src, self.name, compiler=compiler, out=out)
        return CLibrary(path, self.name, self.nx, self.nw, self.nc, self.precision)

    def software_in_the_loop(self, plant, x0, t_span=None, *, rate: float = 500.0, substeps: int = 4):
        """Fly ``plant`` with this C controller at ``rate`` Hz: :func:`hierflat.export.software_in_the_loop`."""
        from .sil import software_in_the_loop

        return software_in_the_loop(self, plant, x0, t_span, rate=rate, substeps=substeps)

    def summary(self) -> str:
        """What was written and checked, for a terminal."""
        head = f"exported {self.code.architecture} controller '{self.name}' ({self.precision}) to {self.directory}/"
        body = "files: " + ", ".join(p.name for p in self.files)
        chk = str(self.check) if self.check is not None else f"NOT checked: {self.note}"
        return "\n".join([head, body, chk])


def _reference(controller, plant_loop, tr_fn, n0: int):
    """The Python controller read as the C export's arrays: (x, c) -> (w, dc), raising SingularityError."""
    n_prol = controller.linearization.n - n0

    def run(t, x, c):
        xe = np.concatenate([x, c[:n_prol]])
        cr = c[n_prol:]
        wext = np.asarray(controller.output(t, xe, cr), dtype=float)
        wt = plant_loop.plant_inputs(xe, wext)
        w = tr_fn(x, wt) if tr_fn is not None else wt
        dce = plant_loop.derivative(xe, wext)[n0:]
        dcr = np.asarray(controller.derivative(t, xe, cr), dtype=float)
        return np.asarray(w, dtype=float), np.concatenate([dce, dcr])

    return run


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    scale = float(np.max(np.abs(b))) if b.size else 0.0
    return float(np.max(np.abs(a - b))) / scale if scale > 0 else float(np.max(np.abs(a - b), initial=0.0))


def _check(exp: CExport, controller, start_ext, compiler, seed: int) -> ExportCheck:
    code = exp.code
    lin = controller.linearization
    n0 = lin.system.n
    with tempfile.TemporaryDirectory(prefix="hierflat-c-") as tmp:
        tmp = Path(tmp)
        up = exp.name.upper()
        if exp.precision == "double":
            dbl = CLibrary(build_c(exp.directory, exp.name, compiler=compiler, defines=[f"{up}_CHECK_KERNELS"],
                                   out=tmp / "check.so"), exp.name, exp.nx, exp.nw, exp.nc)  # fmt: skip
            own = None
        else:  # the same design in double beside it, for the float error
            ddir = tmp / "double"
            ddir.mkdir()
            twin = c_controller(controller, name=exp.name, compensator_start=code.compensator_start or None)
            (ddir / f"{exp.name}.h").write_text(twin.header)
            (ddir / f"{exp.name}.c").write_text(twin.source)
            dbl = CLibrary(build_c(ddir, exp.name, compiler=compiler, defines=[f"{up}_CHECK_KERNELS"],
                                   out=tmp / "check.so"), exp.name, exp.nx, exp.nw, exp.nc)  # fmt: skip
            code = twin
            own = CLibrary(build_c(exp.directory, exp.name, compiler=compiler, out=tmp / "float.so"), exp.name,
                           exp.nx, exp.nw, exp.nc, "float")  # fmt: skip
        kchecks = []
        for k in code.kernels:
            f = dbl.kernel(k.name, len(k.arg_sizes))

            def call(*args, f=f, k=k):
                arrs = [np.ascontiguousarray(a, dtype=float) for a in args]
                out = np.empty(k.size)
                f(*[dbl._p(a) for a in arrs], dbl._p(out))
                return out

            kchecks.append(k.check(call))
        tr = getattr(lin, "input_transform", None)
        tr_fn = None
        if tr is not None:
            import sympy as sp

            tr_fn = compile_exprs(list(tr.alpha + tr.beta * sp.Matrix(tr.new_inputs)),
                                  [lin.system.states, tr.new_inputs], name="input transformation",
                                  subs=dict(tr.params))  # fmt: skip
        ref = _reference(controller, PlantLoop.build(lin.system, lin), tr_fn, n0)
        rng = np.random.default_rng(seed)
        start = np.asarray(start_ext, dtype=float)
        code0, c0 = dbl.init(start[:n0])
        if code0:
            raise ValueError(f"{exp.name}_init returned {code0} at the start state: {RETURN_CODES.get(code0, '')}")
        cs0 = dbl.output(code.t0, start[:n0], c0)[0]
        if cs0:
            raise ValueError(
                f"{exp.name}_output returns {cs0} at the start state and t0 ({RETURN_CODES.get(cs0, '?')}): the "
                f"controller cannot start there; give a start off the singular set (x0, compensator_start: for "
                f"the quadrotor a nonzero thrust)"
            )
        c_ref0 = np.asarray(controller.initial_state(np.concatenate([start[:n0], c0[: lin.n - n0]])), dtype=float)
        if not np.allclose(
            c0[lin.n - n0 :], c_ref0, rtol=EQUAL_RTOL, atol=EQUAL_RTOL * (1 + np.max(np.abs(c_ref0), initial=0))
        ):
            raise AssertionError(f"{exp.name}_init differs from the controller's initial state: {c0} vs {c_ref0}")
        worst_w = worst_dc = 0.0
        worst_f = 0.0
        singular = compared = undefined = float_failed = 0
        t0, tf = code.t0, code.tf
        for k in range(CHECK_STATES):
            scale = 0.05 if k < CHECK_STATES // 2 else 0.3
            x = start[:n0] + scale * (1 + np.abs(start[:n0])) * rng.standard_normal(n0)
            c = c0 + scale * (1 + np.abs(c0)) * rng.standard_normal(c0.size)
            t = float(rng.uniform(t0, tf))
            cw, w = dbl.output(t, x, c)
            cd, dc = dbl.derivative(t, x, c)
            try:
                with np.errstate(all="ignore"):
                    rw, rdc = ref(t, x, c)
            except SingularityError:
                if cw not in (1, 4) or cd not in (1, 4):
                    raise AssertionError(
                        f"at t = {t}, x = {x.tolist()}, c = {c.tolist()} the Python controller is singular and "
                        f"{exp.name}_output returned {cw}; please report it"
                    ) from None
                singular += 1
                continue
            except (ValueError, TypeError, ArithmeticError) as exc:
                # outside the model's domain (the root of a negative number, a log of zero): the Python
                # controller cannot evaluate it, and the C must say so (4) rather than return numbers
                if cw == 0 or cd == 0:
                    raise AssertionError(
                        f"at t = {t}, x = {x.tolist()}, c = {c.tolist()} the Python controller cannot evaluate "
                        f"the model ({type(exc).__name__}: {exc}) and {exp.name}_output returned {cw} with "
                        f"w = {w.tolist()}; please report it"
                    ) from None
                undefined += 1
                continue
            if cw or cd:
                raise AssertionError(
                    f"at t = {t}, x = {x.tolist()}, c = {c.tolist()} {exp.name}_output returned {cw} "
                    f"({RETURN_CODES.get(cw, '?')}) where the Python controller gives w = {rw.tolist()}; "
                    "please report it"
                )
            ew, ed = _rel(w, rw), _rel(dc, rdc)
            if not (ew <= EQUAL_RTOL and ed <= EQUAL_RTOL):
                raise AssertionError(
                    f"{exp.name}: the C controller differs from the Python controller at t = {t}, x = {x.tolist()}, "
                    f"c = {c.tolist()}: w {w.tolist()} vs {rw.tolist()} (relative {ew:.1e}), dc {dc.tolist()} vs "
                    f"{rdc.tolist()} (relative {ed:.1e}); please report it"
                )
            worst_w, worst_dc = max(worst_w, ew), max(worst_dc, ed)
            if own is not None:
                cf, wf = own.output(t, x, c)
                if cf == 0 and np.all(np.isfinite(wf)):
                    worst_f = max(worst_f, _rel(wf, rw))
                else:
                    float_failed += 1
            compared += 1
        if compared == 0:
            raise ValueError(
                f"{exp.name}: every random state near the start was singular or outside the model's domain "
                f"({singular} singular, {undefined} undefined); give a start state inside it, off the singular "
                f"set (x0=...)"
            )
        if float_failed > compared // 2:
            raise ValueError(
                f"{exp.name}: the float build fails (returns nonzero) at {float_failed} of {compared} states where "
                f"the double build works: single precision cannot evaluate this design (a determinant or a "
                f"parameter beyond float's range); export it with precision='double' or rescale the model"
            )
    return ExportCheck(exp.name, tuple(kchecks), compared + singular + undefined, singular, worst_w, worst_dc,
                       worst_f if own is not None else None, undefined, float_failed)  # fmt: skip


def export_c(
    controller,
    directory,
    *,
    name: str,
    precision: str = "double",
    x0=None,
    compensator_start=None,
    check: bool = True,
    compiler: str | None = None,
    units=None,
    seed: int = 0,
) -> CExport:
    """Write ``controller`` as C99 into ``directory`` and check it (see the module documentation).

    Parameters
    ----------
    controller : TwoLevelController or ThreeLevelController
        The designed hierarchy, with its plan.
    directory : path
        Created if missing; the export's files are replaced.
    name : str
        Prefix of the files and identifiers (``NAME_init``, ...): a C identifier.
    precision : {"double", "float"}
    x0 : array_like, optional
        The extended start state (plant states, then the compensators of prolonged inputs, as the
        simulators take it): the compensators' start values and the states the check draws around.
    compensator_start : array_like, optional
        Instead of ``x0``: only the compensators' start values.
    check : bool
        Build with the system C compiler and compare with the Python controller (skipped, with a note,
        when there is no compiler).
    compiler : str, optional
        The C compiler (default ``$CC``, else cc/gcc/clang).
    units : mapping, optional
        Units of the plant's states and inputs for the README (the design's own are used).
    seed : int
        Of the check's random states.

    Returns
    -------
    CExport

    Raises
    ------
    TypeError
        For a controller the export cannot write (the message names it).
    ValueError
        For a name that is not a C identifier (the message gives the rule), an unsupported plan or
        reference, or a missing compensator start.
    AssertionError
        If the check finds the C unequal to the Python controller (a bug; please report it).
    """
    check_c_name(name)
    lin = getattr(controller, "linearization", None)
    start = None
    if x0 is not None:
        if lin is None:
            raise TypeError(f"cannot export a controller of class {type(controller).__name__}")
        start = np.asarray(x0, dtype=float).ravel()
        if start.size not in (lin.n, lin.system.n) or not np.all(np.isfinite(start)):
            raise ValueError(
                f"x0 must be {lin.n} finite numbers (the extended start state {list(lin.extended_system.state_names)})"
                f" or {lin.system.n} (the plant's), got {np.asarray(x0).ravel().tolist()}"
            )
        if start.size == lin.n:
            if compensator_start is None:
                compensator_start = start[lin.system.n :]
            elif not np.array_equal(np.asarray(compensator_start, dtype=float).ravel(), start[lin.system.n :]):
                raise ValueError(
                    f"x0 gives the compensators {start[lin.system.n :].tolist()} and compensator_start gives "
                    f"{np.asarray(compensator_start).ravel().tolist()}: give one of the two"
                )
    code = c_controller(controller, name=name, precision=precision, compensator_start=compensator_start,
                        extra_units=units)  # fmt: skip
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    files = {
        f"{name}.h": code.header,
        f"{name}.c": code.source,
        "Makefile": _makefile(name),
        "CMakeLists.txt": _cmake(name),
        "README.md": _readme(code),
    }
    paths = []
    for fname, text in files.items():
        p = directory / fname
        p.write_text(text)
        paths.append(p)

    def made(check_=None, note=""):
        return CExport(directory, name, precision, tuple(paths), code, check_, note, controller)

    if not check:
        return made(note="check=False")
    if find_compiler(compiler) is None:
        return made(note="no C compiler found (install gcc or set $CC), so the export was not built or checked")
    if start is None:
        start = np.concatenate([np.zeros(lin.system.n), np.asarray(code.compensator_start)])
    elif start.size == lin.system.n:
        start = np.concatenate([start, np.asarray(code.compensator_start)])
    return made(_check(made(), controller, start, compiler, seed))


def _makefile(name: str) -> str:
    flags = " ".join(C_FLAGS)
    return (
        f"# Builds {name}.o, lib{name}.a and lib{name}.so (generated by hierflat).\n"
        "CC ?= cc\n"
        f"CFLAGS ?= {flags}\n"
        "\n"
        f"all: lib{name}.a lib{name}.so\n"
        "\n"
        f"{name}.o: {name}.c {name}.h\n"
        "\t$(CC) $(CFLAGS) -c $< -o $@\n"
        "\n"
        f"lib{name}.a: {name}.o\n"
        "\t$(AR) rcs $@ $^\n"
        "\n"
        f"lib{name}.so: {name}.c {name}.h\n"
        "\t$(CC) $(CFLAGS) -fPIC -shared $< -o $@ -lm\n"
        "\n"
        "clean:\n"
        f"\trm -f {name}.o lib{name}.a lib{name}.so\n"
        "\n"
        ".PHONY: all clean\n"
    )


def _cmake(name: str) -> str:
    return (
        "cmake_minimum_required(VERSION 3.10)\n"
        f"project({name} C)\n"
        "set(CMAKE_C_STANDARD 99)\n"
        "set(CMAKE_C_STANDARD_REQUIRED ON)\n"
        "set(CMAKE_C_EXTENSIONS OFF)\n"
        f"add_library({name} {name}.c)\n"
        f"target_include_directories({name} PUBLIC ${{CMAKE_CURRENT_SOURCE_DIR}})\n"
        f"find_library(MATH_LIBRARY m)\n"
        f"if(MATH_LIBRARY)\n  target_link_libraries({name} PUBLIC ${{MATH_LIBRARY}})\nendif()\n"
        f'if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")\n'
        f"  target_compile_options({name} PRIVATE -Wall -Wextra -pedantic)\nendif()\n"
    )


def _table(names, units) -> list[str]:
    rows = ["| index | name | unit |", "|---|---|---|"]
    for i, nm in enumerate(names):
        rows.append(f"| {i} | `{nm}` | {units.get(nm, '')} |")
    return rows


def _readme(code: CController) -> str:
    n, up = code.name, code.name.upper()
    T = "double" if code.precision == "double" else "float"
    held = "held at z(tf) after tf" if code.hold else "defined on [T0, TF] only: after TF the functions return 2"
    lines = [
        f"# {n}: the {code.architecture} hierarchy, exported by hierflat",
        "",
        f"C99 ({T}), only `math.h`, no dynamic allocation, no global that changes: every function is reentrant.",
        "Build with `make` (a static and a shared library) or CMake (`add_subdirectory`), or add "
        f"`{n}.c` to your project and link `-lm`.",
        "",
        "## Call sequence",
        "",
        "```c",
        f'#include "{n}.h"',
        (
            f"{T} x[{up}_NX], c[{up}_NC], w[{up}_NW];"
            if code.controller_state_names
            else f"{T} x[{up}_NX], w[{up}_NW], *c = NULL;  /* {up}_NC = 0: no controller state */"
        ),  # fmt: skip
        "/* at start: x = the measured plant state */",
        f"{n}_init(x, c);",
        f"/* every tick of dt seconds, at time t (plan time: from {up}_T0 = {code.t0:g} to {up}_TF = {code.tf:g}) */",
        f"if ({n}_step(t, dt, x, c, w) == 0) {{",
        "    /* send w to the actuators and hold it until the next tick */",
        "}",
        "```",
        "",
        f"`{n}_step` computes w at t and advances the controller's state c to t + dt (classical Runge-Kutta 4 "
        "with x held over the tick). A variable-step integrator may instead call "
        f"`{n}_output(t, x, c, w)` and `{n}_derivative(t, x, c, dc)` (the controller's ODE dc/dt).",
        "",
        "Return codes (on a nonzero code the outputs are left untouched):",
        "",
    ]
    lines += [f"- `{k}`: {v}" for k, v in RETURN_CODES.items()]
    lines += [
        "",
        f"The plan is {held}."
        + (
            ""
            if code.hold
            else " A tick that ends after TF (t in (TF - dt, TF]) still "
            "succeeds: its later Runge-Kutta stages read the plan at TF."
        ),
        "",
        "The functions test for NaN and infinity (code 4): do not build them with `-ffast-math`, which "
        "removes such tests."
        + (
            " In float, t loses precision far from 0 (the spacing of floats at 86400 s "
            "is 8 ms): keep the plan's times near 0."
            if code.precision == "float"
            else ""
        ),
        "",
        f"## x: the measured plant state ({up}_NX = {len(code.state_names)})",
        "",
        *_table(code.state_names, code.units),
        "",
        f"## w: the plant's inputs ({up}_NW = {len(code.input_names)})",
        "",
        *_table(code.input_names, code.units),
        "",
        f"## c: the controller's states ({up}_NC = {len(code.controller_state_names)})",
        "",
        "The compensators of prolonged inputs (integrators the controller runs in front of the plant), then, "
        "for the three-level hierarchy, the flat reference system's state xi_d.",
        "",
        *_table(code.controller_state_names, code.units),
        "",
    ]
    if code.compensator_start:
        lines += [
            f"`{n}_init` starts the compensators at {list(code.compensator_start)} (the design's start).",
            "",
        ]
    if code.reference_start is not None:
        lines += [
            f"`{n}_init` starts xi_d " + ("at T of the measured start state (the tracking loop starts with zero "
            "error)." if isinstance(code.reference_start, str) else f"at the design's constant "
            f"{list(code.reference_start)}, whatever state is measured."),
            "",
        ]  # fmt: skip
    lines += [
        "Compute the tick's time as `t = T0 + k * dt` rather than adding dt up: added up, the rounding "
        "of many ticks can carry the last one past TF (code 2), in float within seconds.",
        "Where the model is undefined (code 4) a math function may have set `errno` (EDOM); build with "
        "`-fno-math-errno` if nothing must change it.",
        "",
    ]
    return "\n".join(lines)

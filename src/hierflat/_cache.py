"""The compiled engine's kernel cache: a private folder, verified sources, numba's cache confined to it.

:mod:`hierflat.engine` generates one Python module per closed-loop structure
and compiles it with numba (``@njit(cache=True)``).  Compilation takes seconds,
so the module and numba's compiled code are kept in a folder on disk,
``$HIERFLAT_CACHE_DIR/kernels`` (default ``~/.cache/hierflat/kernels``), and
reused by later processes.  Anything read back from that folder ends up as code
run by this process: numba's index (``.nbi``) and data (``.nbc``) files are
pickles, and the data files hold machine code.  So the cache is treated as
code, not as data:

* **The folders are private.**  The cache root, ``kernels`` and
  ``kernels/__pycache__`` (where numba writes) are created with mode 0700.
  Before use each must be a real folder (``kernels`` and ``__pycache__`` are
  checked with :func:`os.lstat`, so a symbolic link is refused; the root may be
  a link of yours to a folder of yours), owned by this process's effective
  user, and not writable by its group or by others, and the process must be
  able to write it.  Otherwise the disk cache is not used at all: one
  :class:`CacheWarning` names the folder, what is wrong with it and how to fix
  it, and the kernels are compiled in memory (numba's ``cache=False``), which
  gives the same results, only a slower start.
* **Generated modules come from their source text, never from bytecode.**  The
  module is named after the SHA-256 of its source.  The ``.py`` file on disk is
  read and compared with the source that was just generated (a mismatch is a
  corrupt entry: named in a warning and rewritten); the module is then
  executed from that verified text, ``compile(source, path, "exec")`` into a
  fresh module object.  importlib is not involved, so no ``.pyc`` is ever read
  or written, and a planted ``__pycache__/*.pyc`` is inert.  The ``.py`` file
  exists for tracebacks and for people; it is never executed.
* **numba's cache is pinned to the verified folder and every file is checked
  before numba unpickles it.**  Each function that asks for ``cache=True`` gets
  a numba cache object whose folder is ``kernels/__pycache__`` (whatever
  ``NUMBA_CACHE_DIR`` says, and without numba's fall-back to
  ``~/.cache/numba``), whose source stamp is the SHA-256 of the verified source
  (so an index written for other source is ignored, as numba does), and which
  opens every index and data file without following symbolic links and checks
  the *opened* file (:func:`os.fstat`: a regular file, owned by this user, not
  writable by group or others) before a byte of it is unpickled.  A file that
  fails is refused, removed and rebuilt, with a warning naming it.  Files are
  written with mode 0600 through a temporary file and :func:`os.replace`, so
  two processes compiling the same kernel at once never see a half-written
  file.
* **A C library is opened only as it was built.**  Where the closed loop is
  built by the C compiler (:mod:`hierflat.sim.native`), its library
  ``kernels/native/hf_<key>.so`` is written beside a record of its SHA-256;
  it is opened without following links, the opened file is checked as above
  and hashed, and only a file with the recorded digest is handed to the
  dynamic loader (through that same open file, ``/proc/self/fd``, where it
  exists).  A library that loads but does not hold its key is refused too.
* **A corrupt entry heals.**  A ``.py`` whose text is not the generated source,
  an index or data file that cannot be unpickled or rebuilt (truncated,
  garbage) is named in one warning, removed, and rebuilt; the run goes on.
  A cache that cannot be created or written falls back to the in-memory
  compile with one warning.

What is still trusted: numba, LLVM and Python themselves; files in the private
folder that *this user* wrote (numba's data files are machine code and carry no
signature, so anything running as this user can change what later runs
execute, as it can change the installed packages); and the folders above the
cache root (if a folder above it is writable by someone else they can move the
cache away, but the per-file checks still refuse any file they write).  On a
platform without POSIX owners (Windows) the owner and mode checks are skipped;
everything else holds.

Warnings are emitted with :func:`warnings.warn`, so under Python's default
filters a message is shown once per process.
"""

from __future__ import annotations

import ast
import contextlib
import ctypes
import errno
import functools
import hashlib
import io
import linecache
import os
import pickle
import stat
import sys
import tempfile
import threading
import types
import uuid
import warnings
from pathlib import Path

from .errors import CacheWarning

__all__ = [
    "CacheWarning",
    "cache_root",
    "cache_dir",
    "folder_problem",
    "file_problem",
    "generated_source",
    "load_module",
    "keep_source",
    "cached_library",
    "CacheRefused",
]

_LOCK = threading.Lock()
_LOADED: dict[str, types.ModuleType] = {}  # modules of this process, keyed by source hash (results never depend on it)

_O_READ = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NONBLOCK", 0)
_O_WRITE = (
    os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
)  # fmt: skip


def cache_root() -> Path:
    """The cache root: ``$HIERFLAT_CACHE_DIR``, or ``~/.cache/hierflat``."""
    env = os.environ.get("HIERFLAT_CACHE_DIR")
    base = Path(env).expanduser() if env else Path.home() / ".cache" / "hierflat"
    return Path(os.path.abspath(base))


def cache_dir(root: Path | None = None) -> Path:
    """The folder of the generated kernel modules, ``<root>/kernels``; numba's files go to its ``__pycache__``."""
    return (cache_root() if root is None else Path(root)) / "kernels"


def _euid() -> int | None:
    """The user the cache must belong to (None where the platform has no POSIX owners)."""
    return os.geteuid() if hasattr(os, "geteuid") else None


def _user(uid: int) -> str:
    try:
        import pwd

        return f"uid {uid} ({pwd.getpwuid(uid).pw_name})"
    except (ImportError, KeyError):
        return f"uid {uid}"


def _owner_mode_problem(st: os.stat_result, uid: int | None) -> str | None:
    if uid is None:
        return None
    if st.st_uid != uid:
        return f"is owned by {_user(st.st_uid)}, not by you ({_user(uid)})"
    if st.st_mode & 0o022:
        return f"is writable by its group or by others (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def folder_problem(path: str | os.PathLike, uid: int | None, *, follow_symlinks: bool = False) -> str | None:
    """Why ``path`` is not a folder hierflat may load compiled code from (None if it may).

    Parameters
    ----------
    path : path-like
    uid : int or None
        The user who must own it (normally the effective uid; None skips the
        owner and mode checks, as on platforms without POSIX owners).
    follow_symlinks : bool
        Accept a symbolic link owned by ``uid`` and check the folder it points
        to (used for the cache root only); otherwise a link is refused.

    Returns
    -------
    str or None
        A phrase such as ``"is writable by its group or by others (mode 0775)"``.
    """
    try:
        lst = os.lstat(path)
    except FileNotFoundError:
        return "does not exist"
    except OSError as exc:
        return f"cannot be examined ({exc.strerror or exc})"
    st = lst
    if stat.S_ISLNK(lst.st_mode):
        target = os.readlink(path)
        if not follow_symlinks:
            return f"is a symbolic link (to {target}), not a folder"
        if uid is not None and lst.st_uid != uid:
            return f"is a symbolic link (to {target}) owned by {_user(lst.st_uid)}, not by you ({_user(uid)})"
        try:
            st = os.stat(path)
        except OSError as exc:
            return f"is a symbolic link (to {target}) that cannot be followed ({exc.strerror or exc})"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a folder"
    return _owner_mode_problem(st, uid)


def file_problem(st: os.stat_result, uid: int | None) -> str | None:
    """Why a cache file (given its :func:`os.fstat`) must not be read (None if it may)."""
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    return _owner_mode_problem(st, uid)


class _Refused(Exception):
    """A cache file that must not be read: not ours, writable by others, or a link."""


#: (the name other modules catch)
CacheRefused = _Refused


class _BadEntry(Exception):
    """A cache file that was refused or is corrupt (path, reason)."""

    def __init__(self, path: str, reason: str):
        super().__init__(path, reason)
        self.path = path
        self.reason = reason


def _read_trusted(path: str | os.PathLike, uid: int | None) -> bytes:
    """The bytes of ``path`` if the opened file passes :func:`file_problem`; FileNotFoundError if it is absent."""
    try:
        fd = os.open(path, _O_READ)
    except FileNotFoundError:
        raise
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise _Refused("is a symbolic link") from None
        raise
    with os.fdopen(fd, "rb") as f:
        problem = file_problem(os.fstat(f.fileno()), uid)
        if problem is not None:
            raise _Refused(problem)
        return f.read()


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` with mode 0600: a fresh temporary file, then :func:`os.replace`."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")
    fd = os.open(tmp, _O_WRITE, 0o600)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _warn(message: str) -> None:
    warnings.warn(CacheWarning(message), stacklevel=3)


def _make_private_dirs(path: Path) -> None:
    """Create ``path`` and its missing parents with mode 0700 (existing folders are left as they are)."""
    missing = []
    p = path
    while not os.path.lexists(p) and p.parent != p:
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        try:
            os.mkdir(d, 0o700)
        except FileExistsError:  # another process made it meanwhile; it is checked below
            pass


_IN_MEMORY = "this process compiles the kernels in memory without a disk cache (same results, a slower start)"


def _prepare(root: Path, uid: int | None) -> tuple[Path, Path] | str:
    """(kernels folder, numba folder) ready to use, or the warning that says why the disk cache is not used."""
    kernels = cache_dir(root)
    numba_dir = kernels / "__pycache__"
    for folder, follow in ((root, True), (kernels, False), (numba_dir, False)):
        # created one level at a time, so that nothing is made inside a folder that is then refused
        try:
            _make_private_dirs(folder)
        except OSError as exc:
            where = exc.filename if exc.filename else folder
            return (
                f"hierflat's kernel cache {root} cannot be created ({where}: {exc.strerror or exc}); {_IN_MEMORY}. "
                f"Fix: set HIERFLAT_CACHE_DIR to a folder you can write, or remove what is in the way."
            )
        problem = folder_problem(folder, uid, follow_symlinks=follow)
        if problem is None:
            continue
        if "owned by" in problem:
            fix = f"set HIERFLAT_CACHE_DIR to a folder of your own, or remove {folder} so that hierflat recreates it"
        elif "writable by" in problem:
            fix = f"chmod 700 {folder} (or set HIERFLAT_CACHE_DIR to a folder only you can write)"
        elif "symbolic link" in problem:
            fix = f"remove the link {folder} so that hierflat creates a folder there, or set HIERFLAT_CACHE_DIR"
        else:
            fix = f"remove {folder}, or set HIERFLAT_CACHE_DIR to a folder of your own"
        return (
            f"hierflat's kernel cache folder {folder} {problem}; compiled code loaded from it could have been "
            f"written by someone else, so {_IN_MEMORY}. Fix: {fix}."
        )
    probe = numba_dir / f".write-test-{os.getpid()}-{uuid.uuid4().hex[:12]}"
    try:
        _write_private(probe, b"")
        os.unlink(probe)
    except OSError as exc:
        return (
            f"hierflat's kernel cache folder {numba_dir} is not writable ({exc.strerror or exc}); {_IN_MEMORY}. "
            f"Fix: chmod 700 {numba_dir}, or set HIERFLAT_CACHE_DIR to a folder you can write."
        )
    return kernels, numba_dir


def _ensure_source(path: Path, data: bytes, uid: int | None) -> None:
    """Make ``path`` hold exactly ``data`` (the generated source): a different or untrusted file is replaced."""
    try:
        current = _read_trusted(path, uid)
    except FileNotFoundError:
        current = None
    except (_Refused, OSError) as exc:
        _warn(f"hierflat's cached kernel {path} {exc}: refused, removed and rewritten from the generated source")
        current = b""
    else:
        if current != data:
            _warn(
                f"corrupt cached kernel {path} (its text is not the generated source its name is the hash of): "
                f"removed and rewritten; the kernels are rebuilt from the generated source"
            )
    if current != data:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        _write_private(path, data)


def _without_cache_flags(source: str, filename: str) -> tuple[types.CodeType, list[str], list[tuple[str, str]]]:
    """``source`` compiled with every ``cache=`` decorator argument set to False and signatures taken out.

    Returns the code, the names of the functions that asked for ``cache=True``,
    and ``(name, signature)`` of those whose decorator gave a signature string
    as its first argument (``@njit("int64(float64)", ...)``): the signature is
    removed from the decorator, so nothing compiles while the module executes,
    and :func:`_compile_typed` compiles them once the cache is in place.  The
    text is parsed, not edited: line numbers (which numba's cache files are
    named after) and the functions' bytecode are those of the verified source.
    """
    tree = ast.parse(source, filename)
    cached, typed = [], []
    for node in tree.body:
        if not isinstance(node, ast.FunctionDef):
            continue
        for dec in node.decorator_list:
            if not isinstance(dec, ast.Call):
                continue
            if dec.args and isinstance(dec.args[0], ast.Constant) and isinstance(dec.args[0].value, str):
                typed.append((node.name, dec.args.pop(0).value))
            for kw in dec.keywords:
                if kw.arg == "cache":
                    if not (isinstance(kw.value, ast.Constant) and kw.value.value is False):
                        cached.append(node.name)
                    kw.value = ast.copy_location(ast.Constant(False), kw.value)
    return compile(tree, filename, "exec", dont_inherit=True), cached, typed


def _compile_typed(module: types.ModuleType, typed: list[tuple[str, str]]) -> None:
    """Compile (or load from the cache) each declared signature, in source order, and allow no other.

    A helper called with constant arguments would otherwise be compiled once per
    combination of their values (numba types a constant as a literal): with its
    one signature fixed, every call site shares one compiled function.
    """
    for name, sig in typed:
        disp = module.__dict__[name]
        disp.compile(sig)
        disp.disable_compile()


@functools.cache
def _numba_cache_class():
    """numba's per-function cache, pinned to a verified folder and checking each file before unpickling it.

    Built on numba's ``FunctionCache`` / ``IndexDataCacheFile``; returns None
    when those are not as this module expects (the caller then compiles in
    memory).
    """
    try:
        from numba.core import caching
        from numba.core.dispatcher import Dispatcher

        base_cache = caching.FunctionCache
        base_impl = caching.CompileResultCacheImpl
        base_file = caching.IndexDataCacheFile
        base_locator = caching._CacheLocator
        for cls, names in (
            (base_cache, ("load_overload", "save_overload", "_index_key", "enable")),
            (base_impl, ("rebuild", "reduce", "check_cachable", "get_filename_base")),
            (base_file, ("load", "save", "_load_index", "_load_data", "_open_for_write", "_data_path")),
        ):
            if not all(hasattr(cls, n) for n in names):
                return None
    except (ImportError, AttributeError):  # pragma: no cover - numba without these internals
        return None

    class Locator(base_locator):
        def __init__(self, folder: str, py_file: str, lineno: int, stamp: bytes, uid: int | None):
            self._cache_path = folder
            self._py_file = py_file
            self._lineno = lineno
            self._stamp = stamp
            self._uid = uid

        def ensure_cache_path(self):
            problem = folder_problem(self._cache_path, self._uid)
            if problem is not None:
                raise PermissionError(errno.EACCES, f"{self._cache_path} {problem}")

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return self._stamp

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):  # never offered to numba's own locator search
            return None

    class Impl(base_impl):
        def __init__(self, py_func, locator):  # no locator search: the folder is hierflat's, verified
            self._lineno = py_func.__code__.co_firstlineno
            self._locator = locator
            modname = os.path.splitext(os.path.basename(locator._py_file))[0]
            fullname = f"{modname}.{py_func.__qualname__}"
            self._filename_base = self.get_filename_base(fullname, getattr(sys, "abiflags", ""))

    class IndexFile(base_file):
        def __init__(self, cache_path, filename_base, source_stamp, uid):
            super().__init__(cache_path=cache_path, filename_base=filename_base, source_stamp=source_stamp)
            self._uid = uid
            self.last_data_path = None

        def _trusted(self, path):
            try:
                return _read_trusted(path, self._uid)
            except FileNotFoundError:
                raise
            except _Refused as exc:
                raise _BadEntry(path, f"{exc}: refused, not read") from None
            except OSError as exc:
                raise _BadEntry(path, f"cannot be read ({exc.strerror or exc})") from None

        def _load_index(self):
            path = self._index_path
            try:
                data = self._trusted(path)
            except FileNotFoundError:
                return {}
            try:
                f = io.BytesIO(data)
                version = pickle.load(f)
                if version != self._version:
                    return {}
                stamp, overloads = pickle.loads(f.read())
                if not isinstance(overloads, dict):
                    raise TypeError(f"the index holds a {type(overloads).__name__}, not a dict")
            except Exception as exc:
                raise _BadEntry(path, f"is corrupt ({type(exc).__name__}: {exc})") from None
            return overloads if stamp == self._source_stamp else {}

        def _load_data(self, name):
            path = self._data_path(name)
            self.last_data_path = path
            data = self._trusted(path)  # FileNotFoundError: numba treats it as a miss
            try:
                return pickle.loads(data)
            except Exception as exc:
                raise _BadEntry(path, f"is corrupt ({type(exc).__name__}: {exc})") from None

        @contextlib.contextmanager
        def _open_for_write(self, filepath):
            tmp = f"{filepath}.tmp.{uuid.uuid4().hex[:16]}"
            fd = os.open(tmp, _O_WRITE, 0o600)
            try:
                with os.fdopen(fd, "wb") as f:
                    yield f
                os.replace(tmp, filepath)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise

    class VerifiedCache(base_cache):
        def __init__(self, py_func, folder: str, py_file: str, stamp: bytes, uid: int | None, told: list):
            # numba's Cache.__init__ minus the locator search (see Impl)
            self._told = told  # (shared by the module's functions: its first bad file is named, not all of them)
            self._name = repr(py_func)
            self._py_func = py_func
            self._impl = Impl(py_func, Locator(folder, py_file, py_func.__code__.co_firstlineno, stamp, uid))
            self._cache_path = folder
            self._cache_file = IndexFile(folder, self._impl.filename_base, stamp, uid)
            self.enable()

        def _discard(self, bad: _BadEntry) -> None:
            try:
                os.unlink(bad.path)
                done = "removed; it is rebuilt now"
            except FileNotFoundError:
                done = "already gone; it is rebuilt now"
            except OSError as exc:
                done = f"could not be removed ({exc.strerror or exc}); it is rebuilt in memory"
            if self._told:  # (one warning per module: a tampered folder has a bad file per function)
                return
            self._told.append(bad.path)
            _warn(
                f"hierflat's kernel cache file {bad.path} {bad.reason}; {done} (any other bad file of this "
                f"module's functions is removed and rebuilt the same way, without a warning of its own)"
            )

        def load_overload(self, sig, target_context):
            try:
                return super().load_overload(sig, target_context)
            except _BadEntry as bad:
                self._discard(bad)
                return None

        def _load_overload(self, sig, target_context):
            if not self._enabled:
                return None
            key = self._index_key(sig, target_context.codegen())
            data = self._cache_file.load(key)
            if data is None:
                return None
            try:
                return self._impl.rebuild(target_context, data)
            except Exception as exc:
                path = self._cache_file.last_data_path or self._cache_file._index_path
                raise _BadEntry(path, f"cannot be rebuilt ({type(exc).__name__}: {exc})") from None

        def save_overload(self, sig, data):
            for _attempt in range(2):
                try:
                    super().save_overload(sig, data)
                    return
                except _BadEntry as bad:  # the index went bad since it was read: drop it, write a fresh one
                    self._discard(bad)
                except OSError as exc:
                    _warn(
                        f"hierflat could not write compiled code to its kernel cache {self._cache_path} "
                        f"({exc.strerror or exc}); this process uses the code compiled in memory. "
                        f"Fix: make the folder writable, or set HIERFLAT_CACHE_DIR to a folder you can write."
                    )
                    self.disable()
                    return

    def install(module: types.ModuleType, names: list[str], folder: str, py_file: str, stamp: bytes, uid) -> None:
        told: list = []
        for name in names:
            disp = module.__dict__.get(name)
            if isinstance(disp, Dispatcher) and isinstance(getattr(disp, "_cache", None), caching.NullCache):
                disp._cache = VerifiedCache(disp.py_func, folder, py_file, stamp, uid, told)

    return install


def _exec_module(source: str, key: str, disk: tuple[Path, Path, bytes, int | None] | None) -> types.ModuleType:
    """Execute the verified ``source`` as a fresh module; with ``disk``, numba caches its functions there."""
    name = f"hierflat_kernels_{key}"
    if disk is None:
        filename = f"<hierflat kernels {key}>"
        # tracebacks and numba's error messages read source lines through linecache; mtime None: never evicted
        linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    else:
        filename = str(disk[0])
    code, cached, typed = _without_cache_flags(source, filename)
    module = types.ModuleType(name)
    module.__file__ = filename
    sys.modules[name] = module
    try:
        exec(code, module.__dict__)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    if disk is not None and cached:
        install = _numba_cache_class()
        if install is None:  # pragma: no cover - a numba whose cache internals differ
            _warn(
                "this numba's cache internals are not the ones hierflat checks files through; "
                f"{_IN_MEMORY}. Fix: install a numba version hierflat supports."
            )
        else:
            py_file, numba_dir, stamp, uid = disk
            install(module, cached, str(numba_dir), str(py_file), stamp, uid)
    try:
        _compile_typed(module, typed)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return module


def generated_source(key: str, build, *, root: str | os.PathLike | None = None) -> str:
    """The generated source recorded under ``key``, or ``build()`` recorded there; saves generating it again.

    Generating a closed loop's source (common subexpressions, printing and the
    check of every kernel against its symbolic source) takes longer than
    loading its compiled code, so the cache also keeps, for each ``key`` (a
    hash of everything the text depends on, which the caller computes), the
    SHA-256 of the source it generated: ``kernels/sources/<key>``.  The source
    (``build()`` after a first line ``# hierflat source key: <key>``) is then
    the module file ``hf_<hash>.py``, read under the checks of every cached
    file and used only if its text has that SHA-256 and that first line (a
    record naming the module of another structure is refused).  A missing
    entry means ``build()``; a corrupt record is named in a
    :class:`CacheWarning` and rebuilt (a corrupt module file is named by
    :func:`load_module`, which rewrites it).  Without a usable cache, the
    source is returned unrecorded.

    Parameters
    ----------
    key : str
        Hex digits (the name of the record).
    build : callable
        ``build() -> str``, the generated source.
    root : path-like, optional
        Cache root (default :func:`cache_root`).
    """
    if not key or any(ch not in "0123456789abcdef" for ch in key):
        raise ValueError(f"a source key must be lower-case hex digits, got {key!r}")
    head = f"# hierflat source key: {key}\n"
    uid = _euid()
    try:
        base = cache_root() if root is None else Path(os.path.abspath(Path(root).expanduser()))
    except RuntimeError:
        return head + build()
    ready = _prepare(base, uid)
    if isinstance(ready, str):
        return head + build()  # (load_module says why)
    kernels, _ = ready
    folder = kernels / "sources"
    record = folder / key
    try:
        digest = _read_trusted(record, uid).decode("ascii").strip()
        if len(digest) != 64 or any(ch not in "0123456789abcdef" for ch in digest):
            raise _Refused("does not hold a SHA-256")
    except FileNotFoundError:
        digest = None
    except (_Refused, OSError, UnicodeDecodeError) as exc:
        _warn(f"hierflat's cached source record {record} cannot be used ({exc}); the source is generated again")
        digest = None
    if digest is not None:
        try:
            data = _read_trusted(kernels / f"hf_{digest[:24]}.py", uid)
        except (FileNotFoundError, _Refused, OSError):
            data = None  # (a module file that is gone or refused: load_module names and rewrites it)
        if data is not None and hashlib.sha256(data).hexdigest() == digest:
            if data.startswith(head.encode("ascii")):
                return data.decode("utf-8")
            # a valid module of another structure: running it would compute another model
            _warn(
                f"hierflat's cached source record {record} names the module of another structure; "
                f"the source is generated again"
            )
    source = head + build()
    try:
        _make_private_dirs(folder)
        problem = folder_problem(folder, uid)
        if problem is None:
            _write_private(record, hashlib.sha256(source.encode("utf-8")).hexdigest().encode("ascii"))
    except OSError:
        pass  # (an unwritable cache costs only the generation next time; load_module says so)
    return source


def load_module(source: str, *, root: str | os.PathLike | None = None, memo: bool = True) -> types.ModuleType:
    """The module generated as ``source``, loaded through the verified cache (see the module docstring).

    Parameters
    ----------
    source : str
        Generated Python source; its functions decorated with ``cache=True``
        are cached by numba in the verified folder.
    root : path-like, optional
        Cache root (default :func:`cache_root`: ``$HIERFLAT_CACHE_DIR`` or
        ``~/.cache/hierflat``).
    memo : bool
        Reuse a module this process already loaded for the same source.

    Returns
    -------
    module

    Warns
    -----
    CacheWarning
        The cache folder was refused or cannot be used (the module is then
        compiled in memory), or an entry was corrupt (it is rebuilt).
    """
    data = source.encode("utf-8")
    digest = hashlib.sha256(data)
    key = digest.hexdigest()[:24]
    with _LOCK:
        if memo:
            hit = _LOADED.get(key)
            if hit is not None:
                return hit
        uid = _euid()
        try:
            base = cache_root() if root is None else Path(os.path.abspath(Path(root).expanduser()))
        except RuntimeError as exc:  # no home folder to put the default cache in
            ready = f"hierflat has no kernel cache folder ({exc}); {_IN_MEMORY}. Fix: set HIERFLAT_CACHE_DIR."
        else:
            ready = _prepare(base, uid)
        disk = None
        if isinstance(ready, str):
            _warn(ready)
        else:
            kernels, numba_dir = ready
            path = kernels / f"hf_{key}.py"
            try:
                _ensure_source(path, data, uid)
            except OSError as exc:
                _warn(
                    f"hierflat cannot write its cached kernel {path} ({exc.strerror or exc}); {_IN_MEMORY}. "
                    f"Fix: make {kernels} writable, or set HIERFLAT_CACHE_DIR to a folder you can write."
                )
            else:
                disk = (path, numba_dir, digest.digest(), uid)
        module = _exec_module(source, key, disk)
        if memo:
            _LOADED[key] = module
        return module


def keep_source(source: str, *, root: str | os.PathLike | None = None) -> None:
    """Write the module file of ``source`` (``hf_<hash>.py``) as :func:`load_module` would, without loading it.

    The closed loop built as C (:mod:`hierflat.sim.native`) never loads the
    numba module, but :func:`generated_source` finds a structure's source
    through that file.  Quiet: a cache that cannot be used costs only the
    generation next time (``load_module`` names the problem when it is used).
    """
    data = source.encode("utf-8")
    uid = _euid()
    try:
        base = cache_root() if root is None else Path(os.path.abspath(Path(root).expanduser()))
    except RuntimeError:
        return
    ready = _prepare(base, uid)
    if isinstance(ready, str):
        return
    kernels, _ = ready
    with contextlib.suppress(OSError):
        _ensure_source(kernels / f"hf_{hashlib.sha256(data).hexdigest()[:24]}.py", data, uid)


def _record_of(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _open_library(path: Path, uid) -> ctypes.CDLL:
    """dlopen ``path`` after the checks of :func:`hierflat._cache.file_problem` on the opened file, and only
    if its bytes have the SHA-256 recorded when it was built (a truncated or foreign file is never mapped:
    the loader would crash on one, or run it)."""
    try:
        record = _read_trusted(_record_of(path), uid).decode("ascii").strip()
    except FileNotFoundError:
        raise _Refused("has no record of its SHA-256") from None
    except UnicodeDecodeError:
        raise _Refused("has a record of its SHA-256 that is not one") from None
    fd = os.open(path, _O_READ)
    try:
        problem = file_problem(os.fstat(fd), uid)
        if problem is not None:
            raise _Refused(problem)
        digest = hashlib.sha256()
        with os.fdopen(os.dup(fd), "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        if digest.hexdigest() != record:
            raise _Refused("is not the library that was built there (its SHA-256 is not the recorded one)")
        via = f"/proc/self/fd/{fd}"
        if not os.path.exists(via):  # (no /proc: the path, checked just now)
            lib = ctypes.CDLL(str(path))
            os.close(fd)
            return lib
        lib = ctypes.CDLL(via)
    except BaseException:
        os.close(fd)
        raise
    # The descriptor stays open for the life of the process, and on purpose: the dynamic loader knows a
    # library by the name it was opened under, and would answer a later /proc/self/fd/<n> with the same n
    # (a descriptor number reused) with this library instead of opening the new file.
    return lib


def cached_library(key: str, build, accept, *, root: str | os.PathLike | None = None, what: str = "the build"):
    """A shared library kept in the verified cache, ``kernels/native/hf_<key>.so``, or built and kept there.

    ``build(folder) -> path`` builds it in a private temporary folder of this
    process; ``accept(lib) -> bool`` says whether a loaded library is the one
    asked for (it holds its key).  A cached library is opened only if the
    opened file passes :func:`file_problem` and its bytes have the SHA-256
    recorded beside it at its build (``.sha256``), and used only if accepted;
    otherwise it is named in a :class:`CacheWarning`, removed and rebuilt.
    This process's own build is loaded from its temporary folder (another
    process may be writing the cache's copy meanwhile) and written to the
    cache (0600, through a temporary file) only once it is accepted.
    Without a usable cache (a :class:`CacheWarning` says why) the library is
    built and loaded all the same.

    Returns
    -------
    (ctypes.CDLL, str)
        The library and the path it was cached at (``"<in memory>"`` if none).

    Raises
    ------
    RuntimeError
        If the build is not accepted.
    """
    uid = _euid()
    try:
        base = cache_root() if root is None else Path(os.path.abspath(Path(root).expanduser()))
        ready = _prepare(base, uid)
    except RuntimeError as exc:  # no home folder for the default cache
        ready = f"hierflat has no kernel cache folder ({exc}); {_IN_MEMORY}. Fix: set HIERFLAT_CACHE_DIR."
    path = None
    if isinstance(ready, str):
        _warn(ready)
    else:
        folder = ready[0] / "native"
        try:
            _make_private_dirs(folder)
            problem = folder_problem(folder, uid)
        except OSError as exc:
            problem = f"cannot be created ({exc.strerror or exc})"
        if problem is not None:
            _warn(
                f"hierflat's kernel cache folder {folder} {problem}; {_IN_MEMORY}. "
                f"Fix: chmod 700 {folder}, or remove it so that hierflat recreates it."
            )
        else:
            path = folder / f"hf_{key}.so"
    if path is not None and os.path.lexists(path):
        try:
            lib = _open_library(path, uid)
            if accept(lib):
                return lib, str(path)
            reason = "holds the library of another closed loop"
        except (OSError, _Refused) as exc:
            reason = f"cannot be used ({exc})"
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass
        except OSError as exc:
            _warn(
                f"hierflat's cached library {path} {reason}, and cannot be removed ({exc.strerror or exc}); "
                f"{_IN_MEMORY}. Fix: remove {path}."
            )
            path = None
        else:
            _warn(f"hierflat's cached library {path} {reason}: removed and rebuilt")
    with tempfile.TemporaryDirectory(prefix="hierflat-build-") as tmp:
        built = build(Path(tmp))
        lib = ctypes.CDLL(str(built))
        if not accept(lib):
            raise RuntimeError(f"the library {what} built is not the one asked for (it does not hold its key)")
        if path is None:
            return lib, "<in memory>"
        data = Path(built).read_bytes()
        try:
            _write_private(path, data)
            _write_private(_record_of(path), hashlib.sha256(data).hexdigest().encode("ascii"))
        except OSError:
            return lib, "<in memory>"  # (an unwritable cache costs only this build next time)
    return lib, str(path)

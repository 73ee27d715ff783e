"""The sweep file: reading and checking it, the lock, appending rows, repairing it, loading it."""

from __future__ import annotations

import csv
import io
import os
import stat
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .errors import SweepFileError, SweepLockedError
from .grid import run_key
from .rows import _parse_param, _statuses

#: Bytes read at most to find a file's first line (the header of a sweep file) before reading the rest.
_HEADER_LIMIT = 1 << 20


_KEY_CHARS = frozenset("0123456789abcdef")
#: Malformed lines listed in an error message (the count is always given).
_LIST_LINES = 12


@dataclass(frozen=True)
class _Scan:
    """What a sweep file holds, checked line by line (nothing is changed by reading it).

    ``rows``: (line number, cells) of the well-formed rows, first occurrence of each run key;
    ``bad``: (line number, why) of the malformed ones; ``torn``: the file ends in a line without its
    newline (a write cut off by a crash), which is not a row; ``size``: bytes up to the torn line.
    """

    header: list[str] | None
    rows: tuple[tuple[int, list[str]], ...]
    bad: tuple[tuple[int, str], ...]
    torn: bool
    size: int


def _not_sweep(path: Path, why: str) -> SweepFileError:
    return SweepFileError(
        f"{path} is not a sweep file ({why}); hierflat left it unchanged. Write the sweep to another file "
        f"(out=... / -o) or move that file away",
        path,
    )


def _check_regular(path: Path, st: os.stat_result | None = None) -> None:
    """Refuse a path that exists and is not a regular file (a device such as /dev/zero, a FIFO, a socket).

    Such a "file" may yield bytes forever or block: it is refused before a byte is read.
    """
    if st is None:
        try:
            st = os.stat(path)
        except FileNotFoundError:
            return
    if stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(21, "is a folder, not a file: give the sweep's CSV file", str(path))
    if not stat.S_ISREG(st.st_mode):
        kind = ("a character device" if stat.S_ISCHR(st.st_mode) else "a block device" if stat.S_ISBLK(st.st_mode)
                else "a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "not a regular file")  # fmt: skip
        raise SweepFileError(
            f"{path} is {kind}, not a regular file; a sweep file must be a regular CSV file. hierflat read "
            f"nothing from it; give a file path (out=... / -o), e.g. -o sweep.csv",
            path,
        )


def _read_header(path: Path, read) -> bytes:
    """Up to :data:`_HEADER_LIMIT` bytes through ``read(n)``: the first line, checked to be a sweep header.

    Returns the bytes read (to be completed by the caller); a first line longer than the limit, or one
    that is not the header of a sweep file, is a :class:`SweepFileError` without reading further.
    """
    head = b""
    while len(head) < _HEADER_LIMIT:
        b = read(_HEADER_LIMIT - len(head))
        if not b:
            return head  # the whole file: short enough to check in full
        head += b
        if b"\n" in b:
            break
    nl = head.find(b"\n")
    if nl < 0:
        raise _not_sweep(path, f"its first line is longer than {_HEADER_LIMIT:,} bytes: not a sweep header")
    _scan(path, head[: nl + 1])  # the header alone: raises for a file that is not a sweep file
    return head


def _scan(path: Path, raw: bytes, params: Sequence[str] | None = None, fingerprint: str | None = None) -> _Scan:
    """Check a sweep file's bytes: header, then every row (cells, run key, status, duplicates).

    With ``params``, the header must have those parameter columns; with ``fingerprint`` (of the base
    scenario), every row's run key must be the key of its parameters.
    """
    if not raw:
        return _Scan(None, (), (), False, 0)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _not_sweep(path, f"not UTF-8 text: byte {exc.start} is {raw[exc.start : exc.start + 1]!r}") from None
    lines = text.split("\n")
    tail = lines.pop()  # "" when the file ends with a newline
    torn = bool(tail)
    size = len(raw) - len(tail.encode("utf-8"))
    if not lines:  # one line without its newline: a header cut off by a crash, or not a sweep file
        if "run_key,scenario".startswith(tail) or tail.startswith("run_key,scenario,"):
            return _Scan(None, (), (), True, 0)
        raise _not_sweep(path, f"its only line is {tail[:60]!r}")
    if "\0" in text:
        raise _not_sweep(path, "it holds NUL bytes (a binary file)")
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in lines]  # a file saved with CRLF line ends
    try:
        header = next(csv.reader([lines[0]]))
    except csv.Error as exc:
        raise _not_sweep(path, f"line 1 is not CSV: {exc}") from None
    if len(header) < 3 or header[:2] != ["run_key", "scenario"] or "status" not in header:
        raise _not_sweep(path, f"its first line is {lines[0][:80]!r}, not the header of a sweep file")
    got = header[2 : header.index("status")]
    if params is not None and got != list(params):
        raise SweepFileError(
            f"{path} holds another sweep (parameters {got}, this one sweeps {list(params)}); hierflat left it "
            f"unchanged. Write to another file (out=... / -o) or delete it",
            path,
        )
    statuses = set(_statuses())
    i_status = header.index("status")
    rows: list[tuple[int, list[str]]] = []
    bad: list[tuple[int, str]] = []
    first: dict[str, int] = {}
    foreign = 0
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue  # a blank line is no row (and no duplicate)
        try:
            cells = next(csv.reader([line]))
        except csv.Error as exc:
            bad.append((n, f"not CSV ({exc})"))
            continue
        if len(cells) != len(header):
            more = "extra" if len(cells) > len(header) else "missing"
            bad.append((n, f"{len(cells)} cells instead of {len(header)} ({more} cells)"))
            continue
        key = cells[0]
        if len(key) != 16 or not set(key) <= _KEY_CHARS:
            bad.append((n, f"{key[:20]!r} is not a run key"))
            continue
        if cells[i_status] not in statuses:
            bad.append((n, f"unknown status {cells[i_status][:30]!r}"))
            continue
        if fingerprint is not None:
            prm = {k: _parse_param(c) for k, c in zip(got, cells[2:i_status])}
            if run_key(fingerprint, prm) != key:
                foreign += 1
                bad.append((n, "its run key is not the key of its parameters in this sweep (the row was edited, "
                               "or comes from another base scenario)"))  # fmt: skip
                continue
        if key in first:
            bad.append((n, f"a second row for run {key} (first on line {first[key]})"))
            continue
        first[key] = n
        rows.append((n, cells))
    if fingerprint is not None and foreign and not rows:
        raise SweepFileError(
            f"{path} holds a sweep of another base scenario: none of its {foreign} run keys matches this "
            f"scenario with its parameters (the scenario or its file changed since, or its rows were run with "
            f"another controller: a sweep's controller= is part of its run keys). hierflat left it unchanged; "
            f"write to another file (out=... / -o) or delete it",
            path,
        )
    return _Scan(header, tuple(rows), tuple(bad), torn, size)


def _bad_lines_text(path: Path, bad: Sequence[tuple[int, str]]) -> str:
    shown = "; ".join(f"line {n}: {why}" for n, why in bad[:_LIST_LINES])
    more = f"; and {len(bad) - _LIST_LINES} more" if len(bad) > _LIST_LINES else ""
    return f"{path} has {len(bad)} malformed row{'s' if len(bad) != 1 else ''} ({shown}{more})"


def _holder_of_lock(fd: int) -> tuple[int | None, str]:
    """The process holding the flock of the file open on ``fd``, and its command line (Linux; else None)."""
    try:
        st = os.fstat(fd)
        ident = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
        with open("/proc/locks", encoding="ascii", errors="replace") as fh:
            for line in fh:
                parts = line.split()
                if "FLOCK" in parts and "->" not in parts and ident in parts:
                    pid = int(parts[parts.index(ident) - 1])
                    try:
                        with open(f"/proc/{pid}/cmdline", "rb") as c:
                            cmd = c.read().replace(b"\0", b" ").decode(errors="replace").strip()
                    except OSError:
                        cmd = ""
                    return pid, cmd[:200]
    except (OSError, ValueError, AttributeError):
        pass
    return None, ""


class _Sheet:
    """The sweep file, held under an exclusive lock while a sweep reads and appends to it.

    :meth:`open` takes the lock without changing a byte; :meth:`scan` reads and checks the file;
    :meth:`start` is the first write (after every check passed): it drops a torn last line, rewrites the
    file without the rows to replace (atomically) and writes the header of a new file; :meth:`append`
    writes complete lines with one ``write`` per batch.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fd: int | None = None
        self._created = False
        self.scanned: _Scan | None = None

    # ------------------------------------------------------------------ lock
    def open(self) -> None:
        _check_regular(self.path)  # before opening: /dev/zero or a FIFO is never read (nor blocked on)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(5):  # the file may be replaced (repaired) by the sweep holding it between open and lock
            flags = os.O_RDWR | os.O_APPEND | getattr(os, "O_CLOEXEC", 0)
            try:
                fd = os.open(self.path, flags | os.O_CREAT | os.O_EXCL, 0o666)
                created = True
            except FileExistsError:
                _check_regular(self.path)
                fd = os.open(self.path, flags | getattr(os, "O_NONBLOCK", 0))
                created = False
                try:
                    _check_regular(self.path, os.fstat(fd))  # replaced between the check and the open
                    if hasattr(os, "set_blocking"):
                        os.set_blocking(fd, True)
                except BaseException:
                    os.close(fd)
                    raise
            if not self._lock(fd):
                pid, cmd = _holder_of_lock(fd)
                os.close(fd)
                raise SweepLockedError(self.path, pid, cmd)
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                self._fd, self._created = fd, created
                return
            os.close(fd)
        raise SweepLockedError(self.path)  # pragma: no cover - replaced five times in a row: someone writes it

    @staticmethod
    def _lock(fd: int) -> bool:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no lock
            return True
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        except OSError as exc:  # pragma: no cover - a file system without locks: go on unlocked
            import errno

            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                return True
            raise
        return True

    # ------------------------------------------------------------------ read
    def read(self) -> bytes:
        """The file's bytes; the first line is read (at most :data:`_HEADER_LIMIT` bytes) and checked first."""
        assert self._fd is not None
        os.lseek(self._fd, 0, os.SEEK_SET)
        fd = self._fd
        chunks = [_read_header(self.path, lambda n: os.read(fd, n))]
        while True:
            b = os.read(self._fd, 1 << 20)
            if not b:
                return b"".join(chunks)
            chunks.append(b)

    def scan(self, params: Sequence[str], fingerprint: str, repair: bool = False) -> _Scan:
        """Check the file (nothing written); malformed rows are an error unless ``repair``."""
        sc = _scan(self.path, self.read(), params, fingerprint)
        if sc.bad and not repair:
            lines = [n for n, _ in sc.bad]
            raise SweepFileError(
                f"{_bad_lines_text(self.path, sc.bad)}; hierflat left the file unchanged and did not resume, "
                f"since their runs would be run again and appended. Delete those lines (their runs are then done "
                f"again), or resume with repair=True (hierflat sweep --repair), which rewrites the file without "
                f"them (atomically) and runs them again",
                self.path,
                lines,
            )
        self.scanned = sc
        return sc

    # ------------------------------------------------------------------ write
    def start(self, columns: list[str], drop: set[int] = frozenset()) -> None:
        """The first write: check the header, then drop a torn line / rewrite without lines ``drop``."""
        assert self._fd is not None and self.scanned is not None
        sc = self.scanned
        if sc.header is not None and sc.header != columns:
            raise SweepFileError(
                f"{self.path} holds a sweep with other columns ({len(sc.header)}) than this one ({len(columns)}: "
                f"the model's inputs and states differ); hierflat left it unchanged. Write to another file "
                f"(out=... / -o) or delete it",
                self.path,
            )
        drop = set(drop) | {n for n, _ in sc.bad}
        if drop:
            self._rewrite(drop, sc.size)
        elif sc.torn:  # a write cut off by a crash: drop the partial line, keep every complete byte
            os.ftruncate(self._fd, sc.size)
        if sc.header is None:
            self._write(self._text([columns]))

    def _rewrite(self, drop: set[int], size: int) -> None:
        """Replace the file by a copy without lines ``drop`` (1-based), atomically, keeping the lock."""
        assert self._fd is not None
        raw = self.read()[:size]
        kept = [ln for n, ln in enumerate(raw.split(b"\n")[:-1], start=1) if n not in drop]
        data = b"".join(ln + b"\n" for ln in kept)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.repair")
        flags = os.O_RDWR | os.O_APPEND | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        fd = os.open(tmp, flags, 0o600)
        try:
            self._lock(fd)  # locked before it takes the file's name: no other sweep can take it
            if hasattr(os, "fchmod"):  # the file keeps its permissions
                os.fchmod(fd, os.fstat(self._fd).st_mode & 0o7777)
            self._write(data, fd)
            os.fsync(fd)
            os.replace(tmp, self.path)
        except BaseException:
            os.close(fd)
            tmp.unlink(missing_ok=True)
            raise
        os.close(self._fd)
        self._fd = fd

    @staticmethod
    def _text(cells: Sequence[Sequence[str]]) -> bytes:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        for c in cells:
            w.writerow(c)
        return buf.getvalue().encode("utf-8")

    def _write(self, data: bytes, fd: int | None = None) -> None:
        fd = self._fd if fd is None else fd
        view = memoryview(data)
        while view:  # one write() for the whole batch; a short write (a full disk) continues, then raises
            n = os.write(fd, view)
            view = view[n:]

    def append(self, cells: list[list[str]]) -> None:
        """Append complete rows: one ``write`` of whole lines (a crash leaves at most a torn last line)."""
        if cells:
            self._write(self._text(cells))

    def close(self) -> None:
        if self._fd is not None:
            try:
                empty = os.fstat(self._fd).st_size == 0
            finally:
                os.close(self._fd)
                self._fd = None
            if self._created and empty:  # nothing was written: leave no file behind
                self.path.unlink(missing_ok=True)


def _read_text(path) -> tuple[_Scan, str]:
    """A sweep file's checked content (for reading it): malformed rows are an error naming their lines."""
    path = Path(path)
    _check_regular(path)
    with open(path, "rb") as fh:
        head = _read_header(path, fh.read)
        raw = head + fh.read()
    sc = _scan(path, raw)
    if sc.header is None:
        raise SweepFileError(f"{path} holds no runs yet (it is empty); run the sweep first", path)
    if sc.bad:
        raise SweepFileError(
            f"{_bad_lines_text(path, sc.bad)}. Delete those lines, or run the sweep again with repair=True "
            f"(hierflat sweep --repair) to rewrite the file without them and run them again",
            path,
            [n for n, _ in sc.bad],
        )
    lines = raw[: sc.size].decode("utf-8").split("\n")
    keep = {1} | {n for n, _ in sc.rows}
    return sc, "".join(ln + "\n" for n, ln in enumerate(lines[:-1], start=1) if n in keep)


def read_rows(path) -> list[dict]:
    """The complete rows of a sweep file as dicts, parameters parsed back (``row["params"]``)."""
    sc, _ = _read_text(path)
    header = sc.header
    params = header[2 : header.index("status")]
    out = []
    for _, cells in sc.rows:
        row = dict(zip(header, cells))
        row["params"] = {k: _parse_param(row[k]) for k in params}
        out.append(row)
    return out


def load_sweep(path):
    """A sweep file as a ``pandas.DataFrame`` (one row per run).

    The file is checked first: a malformed row (a missing or extra cell, an
    unknown status, a second row for one run) raises :class:`SweepFileError`
    naming its line; a torn last line (a write cut off by a crash) is not a
    row and is left out.

    Examples
    --------
    >>> df = load_sweep("sweep.csv")                           # doctest: +SKIP
    >>> df.groupby("decay")["max_error"].max()                 # doctest: +SKIP
    """
    import pandas as pd

    _, text = _read_text(path)
    return pd.read_csv(io.StringIO(text), keep_default_na=True)

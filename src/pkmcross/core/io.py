"""Files: atomic JSON, CSV, text and figure writes, and the run directory a command owns.

The only module (with plotting) that writes. Every file is first written to a hidden name in
its own directory, ``.<name>.partial-<token>`` (figures keep their extension after it so the
writer knows the format), flushed to disk and renamed over the result with ``os.replace``: a
reader sees the previous file, the whole new one or none — never part of one. A temporary
file left by a killed process keeps that hidden name and is removed by the next run there.

A command writing several files does so through a :class:`RunDirectory`: its
``manifest.json`` records the command line, every option requested, the files written so far
(name, bytes, SHA-256), the start and end times, the stage reached and ``"complete"``, true
only once the last file is written. A directory holding a previous run's manifest is taken
over by removing the files that manifest lists; a non-empty directory without one is
refused (files pkmcross did not write are never deleted).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import secrets
import sys
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from pkmcross.core import interrupt
from pkmcross.core.errors import InputError

__all__ = ["write_json", "write_csv", "write_text", "atomic_path", "ensure_dir",
           "RunDirectory", "OutputError", "MANIFEST", "is_partial"]

#: name of the file that describes a run directory
MANIFEST = "manifest.json"
_PARTIAL = re.compile(r"^\..+\.partial-[0-9a-f]{8}(\.[A-Za-z0-9]+)?$")


class OutputError(InputError):
    """An output location that cannot be used; the message names it and says why."""


def is_partial(name: str) -> bool:
    """Whether ``name`` is the hidden temporary name of an unfinished write."""
    return bool(_PARTIAL.match(name))


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def _fsync(path):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path, keep_suffix: bool = True):
    """Yield a temporary path beside ``path``; when the block ends without error the file
    written there replaces ``path`` atomically (``os.replace``), otherwise it is removed.

    The temporary name is hidden, ``.<name>.partial-<8 hex>``, followed by ``path``'s
    extension when ``keep_suffix`` (matplotlib and Pillow choose the format from it)."""
    path = Path(path)
    tail = path.suffix if keep_suffix else ""
    tmp = path.with_name(f".{path.name}.partial-{secrets.token_hex(4)}{tail}")
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f"nothing was written for {path}")
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise


def _write_bytes(path, data: bytes) -> Path:
    path = Path(path)
    with atomic_path(path, keep_suffix=False) as tmp:
        with open(tmp, "xb") as f:
            f.write(data)
    return path


def _json_bytes(data) -> bytes:
    def clean(o):
        if isinstance(o, dict):
            return {str(k): clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        if isinstance(o, np.ndarray):
            return clean(o.tolist())
        if isinstance(o, (float, np.floating)):
            return float(o) if np.isfinite(o) else None
        return o
    return (json.dumps(clean(data), indent=2, default=_default, allow_nan=False) + "\n").encode()


def write_json(path, data) -> Path:
    """Write ``data`` as indented JSON, atomically; NaN/Inf become null (strict JSON)."""
    return _write_bytes(path, _json_bytes(data))


def _csv_bytes(columns: dict) -> bytes:
    import io as _io
    names = list(columns)
    if not names:
        raise InputError("a CSV needs at least one column")
    data = np.column_stack([np.asarray(columns[n], float) for n in names])
    buf = _io.StringIO()
    np.savetxt(buf, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
    return buf.getvalue().encode()


def write_csv(path, columns: dict) -> Path:
    """Write equal-length 1-D columns with a header row, atomically."""
    return _write_bytes(path, _csv_bytes(columns))


def write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8), atomically."""
    return _write_bytes(path, text.encode())


def ensure_dir(path) -> Path:
    """Create ``path`` (and parents); raise :class:`OutputError` naming it if it is not a
    writable directory."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"output directory {p} cannot be created: {e.strerror or e}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise OutputError(f"output directory {p} is not writable")
    return p


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _exists(p: Path) -> bool:
    try:
        return p.exists()
    except OSError:          # e.g. a component that cannot be searched
        return False


class RunDirectory:
    """The directory one command run writes, with its ``manifest.json``.

    Parameters
    ----------
    path : the directory (created, with its parents, by :meth:`open`).
    command : the command's name, recorded.
    requested : dict of every option of the run, recorded in the manifest.
    planned : names of the files the run may write (a file of another name is refused; an
        unknown file of one of these names already in ``path`` makes :meth:`check` refuse).
    argv : the command line (default ``sys.argv``).
    label : how messages name the location (e.g. ``"--out"``).

    Use :meth:`check` before any work (it writes nothing and raises :class:`OutputError`),
    then ``with rd.open(): ...``; an exception in the block marks the manifest
    ``"status": "failed"`` (``"interrupted"`` for KeyboardInterrupt), ``"complete": false``.
    """

    def __init__(self, path, *, command: str, requested: dict, planned, argv=None,
                 label: str = "output directory"):
        self._raw = os.fspath(path)
        self.path = Path(path)
        self.command = command
        self.requested = dict(requested)
        self.planned = tuple(dict.fromkeys([*planned, MANIFEST]))
        self.argv = list(sys.argv if argv is None else argv)
        self.label = label
        self.manifest = None
        self._fd = None

    # --- checks (no side effect) -------------------------------------------------------

    def _err(self, why: str) -> OutputError:
        return OutputError(f"{self.label} {self.path} {why}")

    def check(self) -> list:
        """Refuse a location this run cannot own; return the names a claim would remove.
        Writes nothing."""
        p = self.path
        if self._raw == "":
            raise OutputError(f"{self.label} must name a directory, got ''")
        if p.is_symlink() and not _exists(p):
            raise self._err("is a broken symbolic link")
        if _exists(p):
            if not p.is_dir():
                raise self._err("exists and is not a directory")
            if not os.access(p, os.W_OK | os.X_OK):
                raise self._err("is not writable (permission denied or a read-only file system)")
            try:
                names = os.listdir(p)
            except OSError as e:
                raise self._err(f"cannot be read: {e.strerror or e}") from None
            return self._owned(names)
        anc = p.absolute().parent
        while not _exists(anc) and anc != anc.parent:
            anc = anc.parent
        if not anc.is_dir():
            raise self._err(f"cannot be created: {anc} is a file, not a directory")
        if not os.access(anc, os.W_OK | os.X_OK):
            raise self._err(f"cannot be created: {anc} is not writable (permission denied or "
                            "a read-only file system)")
        return []

    def _owned(self, names) -> list:
        partial = sorted(n for n in names if is_partial(n))
        others = sorted(n for n in names if not is_partial(n))
        if MANIFEST not in others:
            if others:
                shown = ", ".join(others[:3]) + (", …" if len(others) > 3 else "")
                raise self._err(
                    f"already holds {len(others)} file(s) ({shown}) and no pkmcross "
                    f"{MANIFEST}; pkmcross writes only into a new or empty directory or one "
                    "holding a previous pkmcross run, and never deletes files it did not "
                    f"write: choose another {self.label} or empty it")
            return partial
        prev = self._read_previous()
        listed = set(prev["files"]) | set(prev.get("removing", []))
        stray = set(others) - listed - {MANIFEST}
        clash = sorted(stray & set(self.planned))
        if clash:
            raise self._err(f"holds {clash[0]}, which the previous pkmcross run there did not "
                            f"write (not in its {MANIFEST}); move it or choose another "
                            f"{self.label}")
        # metrics first: a stale complete-looking summary goes before anything else
        old = sorted(listed & set(others), key=lambda n: (n != "metrics.json", n))
        return old + partial

    def _read_previous(self) -> dict:
        bad = self._err(f"holds a {MANIFEST} that is not a pkmcross manifest (or is damaged); "
                        f"choose another {self.label}")
        try:
            prev = json.loads((self.path / MANIFEST).read_text())
        except (OSError, ValueError):
            raise bad from None
        if not isinstance(prev, dict) or prev.get("tool") != "pkmcross" \
                or not isinstance(prev.get("files"), dict):
            raise bad
        names = list(prev["files"]) + list(prev.get("removing", []))
        for n in names:
            if not isinstance(n, str) or n in ("", ".", "..", MANIFEST) or "/" in n \
                    or os.sep in n or (os.altsep and os.altsep in n):
                raise bad
        return prev

    # --- claim, write, finish ----------------------------------------------------------

    def open(self) -> "RunDirectory":
        """Create the directory, lock it against a concurrent run, write the manifest
        (``"complete": false``) and remove the previous run's files."""
        p = self.path
        created = []
        q = p.absolute()
        while not _exists(q) and q != q.parent:
            created.append(q)
            q = q.parent
        try:
            p.mkdir(parents=True, exist_ok=True)
            self._lock()
            remove = self.check()
            self.manifest = {
                "tool": "pkmcross", "format": 1, "version": _version(),
                "command": self.command, "argv": self.argv, "cwd": os.getcwd(),
                "directory": str(p.absolute()), "pid": os.getpid(), "requested": self.requested,
                "started": _now(), "finished": None, "complete": False, "status": "running",
                "stage": "starting", "error": None, "planned": list(self.planned),
                "files": {}, "removing": [n for n in remove if not is_partial(n)]}
            self._write_manifest()
            for n in remove:
                (p / n).unlink(missing_ok=True)
            del self.manifest["removing"]
            self._write_manifest()
        except BaseException as e:
            self._unlock()
            if self.manifest is not None and created:
                try:
                    (p / MANIFEST).unlink(missing_ok=True)
                except OSError:
                    pass
            for d in created:
                try:
                    d.rmdir()
                except OSError:
                    break
            self.manifest = None
            if isinstance(e, OSError):
                raise self._err(f"cannot be written: {e.strerror or e}") from None
            raise
        return self

    def _lock(self):
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return
        fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise self._err("is in use by another pkmcross run") from None
        self._fd = fd

    def _unlock(self):
        if self._fd is not None:
            os.close(self._fd)          # closing releases the flock
            self._fd = None

    def __enter__(self):
        if self.manifest is None:
            self.open()
        return self

    def __exit__(self, typ, exc, tb):
        try:
            if exc is not None and self.manifest is not None and not self.manifest["complete"]:
                self.manifest["status"] = ("interrupted" if isinstance(exc, KeyboardInterrupt)
                                           else "failed")
                self.manifest["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0] \
                    if str(exc) else type(exc).__name__
                self.manifest["finished"] = _now()
                try:
                    self._write_manifest()
                except OSError:
                    pass
        finally:
            self._unlock()
        return False

    def _write_manifest(self):
        _write_bytes(self.path / MANIFEST, _json_bytes(self.manifest))

    def _check_name(self, name):
        interrupt.raise_pending()          # no file recorded after an interrupt
        if self.manifest is None:
            raise RuntimeError("RunDirectory.open() first")
        if name not in self.planned or name == MANIFEST:
            raise RuntimeError(f"{name} is not among the planned files {self.planned}")
        return self.path / name

    def _record(self, name, data: bytes | None = None):
        f = self.path / name
        if data is None:
            data = f.read_bytes()
        self.manifest["files"][name] = {"bytes": len(data),
                                        "sha256": hashlib.sha256(data).hexdigest()}
        self._write_manifest()
        return f

    def _write(self, name, data: bytes) -> Path:
        _write_bytes(self._check_name(name), data)
        return self._record(name, data)

    def write_json(self, name, data) -> Path:
        """Write ``name`` as JSON (atomically) and record it."""
        return self._write(name, _json_bytes(data))

    def write_csv(self, name, columns: dict) -> Path:
        """Write ``name`` as CSV (atomically) and record it."""
        return self._write(name, _csv_bytes(columns))

    def write_text(self, name, text: str) -> Path:
        """Write ``name`` as UTF-8 text (atomically) and record it."""
        return self._write(name, text.encode())

    @contextmanager
    def file(self, name):
        """Yield a temporary path (with ``name``'s extension) for a writer that needs one
        (figures, animations); it becomes ``name`` when the block succeeds."""
        with atomic_path(self._check_name(name)) as tmp:
            yield tmp
        self._record(name)

    def stage(self, stage: str, **info):
        """Record the stage the run has reached (and any plain-data ``info``)."""
        interrupt.raise_pending()          # a Ctrl-C swallowed on the way (core.interrupt)
        self.manifest["stage"] = stage
        self.manifest.update(info)
        self._write_manifest()

    def finish(self):
        """Mark the run complete: call after the last file is written."""
        interrupt.raise_pending()          # never complete after an interrupt
        self.manifest.update(stage="done", status="complete", complete=True, finished=_now())
        self._write_manifest()


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("pkmcross")
    except Exception:  # pragma: no cover - not installed
        return "unknown"

"""Keep numba's on-disk cache of the kernels consistent.

numba invalidates a cached function when *its own* source file changes, not when a kernel
it calls (and has compiled in) changes in another file. The kernels of this package call
each other across files, so after any kernel source changes (an upgrade, a local edit) the
package's whole kernel cache is dropped: the sources' combined hash is kept beside the
cache, and a mismatch deletes the package's ``*.nbi``/``*.nbc`` files before anything is
loaded. Costs one hash of a few files at import.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]          # the package
#: the files that hold numba kernels: every compiled twin, ``x_nb.py`` beside ``x.py``
KERNEL_SOURCES = tuple(sorted(str(f.relative_to(_ROOT)) for f in _ROOT.rglob("*_nb.py")))
#: where the stamps of the package's kernel cache live (the sources' hash; compile_all's mark)
STAMP_DIR = _ROOT / "core" / "__pycache__"


def numba_subdir(directory) -> str:
    """The folder numba keeps the cache of the sources in ``directory`` under, inside
    NUMBA_CACHE_DIR: the folder's name and the SHA-1 of its absolute path (numba's
    ``_CacheLocator.get_suitable_cache_subpath``; held to numba by the tests)."""
    sub = os.path.abspath(directory)
    return "_".join([os.path.split(sub)[-1], hashlib.sha1(sub.encode()).hexdigest()])


def _source_dirs():
    """The folders of the package's kernel sources, the generated kernels' folder too."""
    dirs = {(_ROOT / f).parent for f in KERNEL_SOURCES}
    # where pkmcross.model.derive writes the generated modules (its cached_module)
    dirs.add(_ROOT / "model" / "__pycache__" / "derived")
    dirs.add(Path(tempfile.gettempdir()) / f"pkmcross-derived-{os.getuid()}")
    if os.environ.get("PKMCROSS_DERIVED_DIR"):
        dirs.add(Path(os.environ["PKMCROSS_DERIVED_DIR"]))
    return dirs


def _cache_dirs():
    """Where numba keeps the package's cached kernels: beside each source folder
    (``__pycache__``) and, when NUMBA_CACHE_DIR is set, in that folder's own subfolder there
    (named after the folder, not after the package: the other subfolders, other packages'
    caches, are left alone)."""
    base = os.environ.get("NUMBA_CACHE_DIR")
    for d in sorted(_source_dirs()):
        if base:
            yield Path(base) / numba_subdir(d)
        yield d / "__pycache__"


def sources_hash() -> str:
    h = hashlib.sha256()
    for f in KERNEL_SOURCES:
        p = _ROOT / f
        if p.exists():
            h.update(f.encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _purge(stamp: Path, digest: str) -> None:
    """Delete the package's cached kernels unless ``stamp`` holds ``digest``; then write it."""
    try:
        if stamp.exists() and stamp.read_text() == digest:
            return
        for d in _cache_dirs():
            if not d.is_dir():
                continue
            for pat in ("*.nbi", "*.nbc"):
                for f in d.glob(pat):
                    try:
                        f.unlink()
                    except OSError:
                        pass
        # numba keys an entry to its own file's (mtime, size) read when a process starts:
        # a process still running the old sources would otherwise write entries compiled
        # from them *after* this purge, under the unchanged stamp of a file that calls the
        # changed kernels. New mtimes make such late entries stale.
        for f in KERNEL_SOURCES:
            try:
                os.utime(_ROOT / f)
            except OSError:
                pass
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except OSError:          # a read-only install: numba falls back to its user cache dir
        pass


def ensure_consistent() -> None:
    """Drop every cached kernel of this package when a kernel source changed."""
    _purge(STAMP_DIR / "pkmcross-kernels.stamp", sources_hash())


def ensure_generated(key: str) -> None:
    """Drop every cached kernel of this package when the generated kernels the compiled
    code dispatches to changed: ``key`` names them (the generated dispatch's module, whose
    key covers every declared robot's module — its declaration, the generators, sympy).
    A declaration edited, or the generator upgraded, gives new modules under new names that
    the callers' cached code (keyed to their own unchanged files) would still refer to."""
    _purge(STAMP_DIR / "pkmcross-generated.stamp", str(key))

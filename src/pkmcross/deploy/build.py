"""Compile the C library with the system C compiler into a cached shared library.

:func:`build_library` writes :func:`~pkmcross.deploy.sources.library_sources` into a cache
directory keyed by their hash (``$PKMCROSS_C_DIR`` when set, and then only there; else
``~/.cache/pkmcross/c``, else a temporary directory) and runs ``$CC`` (else ``cc``, ``gcc``, ``clang``: the first found)
once; later calls return the built file. :class:`CompilerMissing` says so clearly when no
compiler is there."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from pkmcross.core.errors import InputError, PkmcrossError
from pkmcross.deploy.sources import library_sources, sources_hash

__all__ = ["build_library", "find_compiler", "CompilerMissing", "BuildError", "CFLAGS",
           "write_tree"]

#: flags of the cached build (the export's Makefile uses -O2 too)
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-fPIC")
CACHE_ENV = "PKMCROSS_C_DIR"


class CompilerMissing(InputError):
    """No C compiler on this machine."""


class BuildError(PkmcrossError, RuntimeError):
    """The C compiler (or make, or the example loop) failed: the message has its output."""


def find_compiler() -> str:
    """The C compiler to use: ``$CC``, else the first of cc, gcc, clang on PATH."""
    for cand in ([os.environ["CC"]] if os.environ.get("CC") else []) + ["cc", "gcc", "clang"]:
        path = shutil.which(cand.split()[0])
        if path:
            return path
    raise CompilerMissing("backend='c' and `pkmcross export --rt-check` need a C99 compiler and "
                          "none was found (tried $CC, cc, gcc, clang); install one (e.g. "
                          "`apt-get install gcc`) or use backend='numpy'")


def _cache_dirs():
    if os.environ.get(CACHE_ENV):            # only there (a test session's own directory)
        return [Path(os.environ[CACHE_ENV])]
    return [Path.home() / ".cache" / "pkmcross" / "c",
            Path(tempfile.gettempdir()) / f"pkmcross-c-{os.getuid()}"]


def write_tree(root: Path, files: dict) -> None:
    """Write ``{relative path: text}`` under ``root`` (directories made)."""
    for rel, text in files.items():
        p = Path(root) / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)


#: (robots, flags, compiler, cache location) -> the built library, within this process (the
#: sources' text and hash took 0.8 ms, paid at every controller built)
_BUILT: dict = {}


def build_library(robots, extra_flags=()) -> Path:
    """The shared library with the models of ``robots`` compiled in (built on first use)."""
    cc = find_compiler()
    robots = list(robots)
    memo = (tuple(id(r) for r in robots), tuple(extra_flags), cc, os.environ.get(CACHE_ENV))
    hit = _BUILT.get(memo)
    if hit is not None and all(a is b for a, b in zip(hit[0], robots)) and hit[1].exists():
        return hit[1]
    lib = _build(robots, extra_flags, cc)
    _BUILT[memo] = (robots, lib)
    return lib


def _build(robots, extra_flags, cc) -> Path:
    src = library_sources(robots)
    key = sources_hash(src, " ".join((cc,) + CFLAGS + tuple(extra_flags)))
    for d in _cache_dirs():
        lib = d / key / "libpkmcross.so"
        if lib.exists():
            return lib
    errors = []
    for d in _cache_dirs():
        try:
            d.mkdir(parents=True, exist_ok=True)
            work = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=d))
        except OSError as e:
            errors.append(f"{d}: {e}")
            continue
        write_tree(work, src)
        cfiles = sorted(str(p) for p in (work / "src").glob("*.c"))
        cmd = [cc, *CFLAGS, *extra_flags, "-shared", "-I", str(work / "include"), "-I",
               str(work / "src"), "-o", str(work / "libpkmcross.so"), *cfiles, "-lm"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            shutil.rmtree(work, ignore_errors=True)
            raise BuildError(f"{' '.join(cmd)} failed:\n{r.stderr[-4000:]}")
        try:
            os.replace(work, d / key)
        except OSError:                     # another process built it first
            shutil.rmtree(work, ignore_errors=True)
        return d / key / "libpkmcross.so"
    raise InputError(f"no writable directory for the C library (tried {errors}); set {CACHE_ENV}")

"""The kernel cache's purge (core/kernel_cache.py) reaches numba's cache folders when
NUMBA_CACHE_DIR is set: numba names them after the source folder (not the package), so a
purge that looked for "pkmcross" in the paths left stale kernels there (a helper's edit of
estimators_nb.py ran the old kernels until the folder was deleted by hand)."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np

from pkmcross.core import kernel_cache as kc

_KERNEL = '''
import numba
@numba.njit(cache=True)
def twice(x):
    return 2.0 * x
'''


def test_numba_subdir_is_where_numba_caches_a_folders_sources(tmp_path, monkeypatch):
    """Independent check against numba itself: a cached kernel compiled from a module in
    ``src`` writes its index under NUMBA_CACHE_DIR/numba_subdir(src)."""
    src = tmp_path / "src" / "control"
    src.mkdir(parents=True)
    (src / "k_nb.py").write_text(_KERNEL)
    cache = tmp_path / "cache"
    monkeypatch.setattr("numba.config.CACHE_DIR", str(cache))
    spec = importlib.util.spec_from_file_location("pkmcross_test_k_nb", src / "k_nb.py")
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "pkmcross_test_k_nb", mod)
    spec.loader.exec_module(mod)
    assert mod.twice(np.float64(1.5)) == 3.0
    made = {p.parent.name for p in cache.rglob("*.nbi")}
    assert made == {kc.numba_subdir(src)}, made


def _package(tmp_path, monkeypatch, source):
    """A package under tmp_path/pkg with one kernel source (``source``, relative), its stamp
    folder tmp_path/stamp: kernel_cache pointed at it."""
    root = tmp_path / "pkg"
    (root / source).parent.mkdir(parents=True)
    (root / source).write_text("# kernels\n")
    monkeypatch.setattr(kc, "_ROOT", root)
    monkeypatch.setattr(kc, "KERNEL_SOURCES", (source,))
    monkeypatch.setattr(kc, "STAMP_DIR", tmp_path / "stamp")
    return root


def test_a_changed_source_purges_the_package_folders_in_numba_cache_dir_only(tmp_path,
                                                                              monkeypatch):
    root = _package(tmp_path, monkeypatch, "control/a_nb.py")
    cache = tmp_path / "cache"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    ours = cache / kc.numba_subdir(root / "control")
    theirs = cache / kc.numba_subdir(tmp_path / "elsewhere" / "control")
    for d in (ours, theirs, root / "control" / "__pycache__"):
        d.mkdir(parents=True)
        for f in ("a_nb.f-1.py311.nbi", "a_nb.f-1.py311.1.nbc"):
            (d / f).write_text("x")
    (tmp_path / "stamp").mkdir()
    (tmp_path / "stamp" / "pkmcross-kernels.stamp").write_text("an old hash")
    kc.ensure_consistent()
    assert not list(ours.iterdir()), "stale kernels left in NUMBA_CACHE_DIR"
    assert not list((root / "control" / "__pycache__").glob("*.nb*"))
    assert len(list(theirs.iterdir())) == 2, "another package's cache was deleted"
    assert (tmp_path / "stamp" / "pkmcross-kernels.stamp").read_text() == kc.sources_hash()
    # the same hash again: nothing is deleted
    (ours / "a_nb.f-1.py311.nbi").write_text("x")
    kc.ensure_consistent()
    assert (ours / "a_nb.f-1.py311.nbi").exists()


def test_other_generated_kernels_purge_the_callers_cached_kernels(tmp_path, monkeypatch):
    """ensure_generated (called by mechanism_nb with its generated dispatch's name): a new
    name — new generated modules, which the callers' cached code does not call — drops the
    package's cached kernels; the same name again keeps them. (A caller cached against the
    previous dispatch raised ModuleNotFoundError on loading, or ran the old kernels while
    their file was still there.)"""
    root = _package(tmp_path, monkeypatch, "sim/loop_nb.py")
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    cached = root / "sim" / "__pycache__" / "loop_nb.run-1.py311.nbi"
    cached.parent.mkdir(parents=True)
    kc.ensure_generated("pkmcross_derived_dispatch_nb_aaaa")
    cached.write_text("x")
    kc.ensure_generated("pkmcross_derived_dispatch_nb_aaaa")
    assert cached.exists()
    kc.ensure_generated("pkmcross_derived_dispatch_nb_bbbb")
    assert not cached.exists(), "kernels compiled against the old generated dispatch kept"
    # the sources' own stamp is another file: both checks hold independently
    assert (tmp_path / "stamp" / "pkmcross-generated.stamp").read_text().endswith("bbbb")


def test_mechanism_nb_stamps_its_generated_dispatch():
    from pkmcross.model import mechanism_nb as mk
    assert (kc.STAMP_DIR / "pkmcross-generated.stamp").read_text() == mk._D.__name__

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


def test_a_changed_source_purges_the_package_folders_in_numba_cache_dir_only(tmp_path,
                                                                              monkeypatch):
    root = tmp_path / "pkg"
    (root / "control").mkdir(parents=True)
    (root / "control" / "a_nb.py").write_text("# kernels\n")
    monkeypatch.setattr(kc, "_ROOT", root)
    monkeypatch.setattr(kc, "KERNEL_SOURCES", ("control/a_nb.py",))
    monkeypatch.setattr(kc, "STAMP_DIR", tmp_path / "stamp")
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

"""The cache guard drops numba's cache files exactly when a source file changed."""

from tunebench import _numba_cache


def test_stale_cache_is_dropped_and_fresh_cache_kept(tmp_path, monkeypatch):
    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "plant.py").write_text("x = 1\n")
    cached = pkg / "__pycache__" / "simulator._run_batch-1.py311.nbi"
    monkeypatch.setattr(_numba_cache, "_PACKAGE", pkg)
    monkeypatch.setattr(_numba_cache, "_STAMP", pkg / "__pycache__" / "stamp")

    cached.write_text("compiled")
    _numba_cache.drop_stale_cache()  # no stamp yet: unknown provenance, dropped
    assert not cached.exists()

    cached.write_text("compiled")
    _numba_cache.drop_stale_cache()  # sources unchanged: kept
    assert cached.exists()

    (pkg / "plant.py").write_text("x = 2\n")
    _numba_cache.drop_stale_cache()  # a source changed: dropped
    assert not cached.exists()

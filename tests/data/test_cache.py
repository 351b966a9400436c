"""Tests for numpynerf.data.cache: keys see every change, entries round-trip, and a cache that cannot
be read or written is treated as absent (the caller runs without one)."""
import os

import numpy as np
import pytest
from tests.helpers import FullDisk

from numpynerf.data import cache


def test_folder_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMPYNERF_CACHE", str(tmp_path / "c"))
    assert cache.cache_folder() == tmp_path / "c"
    monkeypatch.delenv("NUMPYNERF_CACHE")
    assert cache.cache_folder() == cache.Path.home() / ".cache" / "numpynerf"


def test_key_changes_with_any_input(tmp_path):
    f = tmp_path / "a.txt"
    f.write_text("one")
    base = cache.cache_key({"files": [cache.file_stamp(f)], "size": 100})
    assert cache.cache_key({"files": [cache.file_stamp(f)], "size": 100}) == base
    assert cache.cache_key({"files": [cache.file_stamp(f)], "size": 50}) != base
    st = os.stat(f)
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 1))             # touched: 1 ns later
    assert cache.cache_key({"files": [cache.file_stamp(f)], "size": 100}) != base


def test_round_trip_and_unreadable_entries(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMPYNERF_CACHE", str(tmp_path / "c"))
    path = cache.cache_path("test", "ab" * 32)
    assert path.parent == tmp_path / "c" and cache.read_cached(path, ["x"]) is None
    arrays = {"x": np.arange(6.0).reshape(2, 3), "y": np.zeros(3, np.uint8)}
    assert cache.write_cached(path, arrays) == path
    back = cache.read_cached(path, ["x", "y"])
    np.testing.assert_array_equal(back["x"], arrays["x"])
    assert cache.read_cached(path, ["x", "z"]) is None               # a key missing
    path.write_bytes(path.read_bytes()[:100])                         # truncated
    assert cache.read_cached(path, ["x"]) is None
    assert list((tmp_path / "c").iterdir()) == [path]                 # no temporary left


def test_unwritable_folder_means_no_cache(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("a file where the cache folder should be")
    monkeypatch.setenv("NUMPYNERF_CACHE", str(tmp_path / "file"))
    with pytest.warns(UserWarning, match="not cached, the run goes on"):
        assert cache.write_cached(cache.cache_path("test", "00" * 32), {"x": np.ones(2)}) is None


def test_a_cache_that_cannot_be_written_is_skipped_with_a_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMPYNERF_CACHE", str(tmp_path))
    FullDisk(monkeypatch, budget=1000)
    path = cache.cache_path("test", "00" * 32)
    with pytest.warns(UserWarning, match=r"no space left on device .*it needs 4\.2 MB.*not "
                                         r"cached, the run goes on"):
        assert cache.write_cached(path, {"x": np.zeros(2 ** 20, np.float32)}) is None
    assert os.listdir(tmp_path) == []

"""Tests for numpynerf.data.lookup: where a data file is found (the flag, then $NUMPYNERF_DATA,
then ./data/) and the errors that name the flag or the variable.  That the lookup recognises a
scene folder and names its layout is checked beside each loader (tests/data/test_llff.py,
tests/data/test_ngp.py)."""
import pytest
from tests.helpers import expect_error

from numpynerf.data.lookup import locate_data_file


# ---------------------------------------------------------------- locate_data_file
@pytest.fixture
def places(tmp_path, monkeypatch):
    """An env folder and a working directory with ./data, both holding fox.jpg."""
    env, cwd = tmp_path / "env", tmp_path / "cwd"
    (cwd / "data").mkdir(parents=True)
    env.mkdir()
    for folder in (env, cwd / "data"):
        (folder / "fox.jpg").write_bytes(b"x")
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("NUMPYNERF_DATA", str(env))
    return env, cwd


def test_find_order_flag_env_local_none(places, tmp_path, monkeypatch):
    env, cwd = places
    flag = tmp_path / "mine.jpg"
    flag.write_bytes(b"x")
    assert locate_data_file("fox.jpg", str(flag)) == (flag, "--image flag")
    assert locate_data_file("fox.jpg") == (env / "fox.jpg", "$NUMPYNERF_DATA")
    (env / "fox.jpg").unlink()
    assert locate_data_file("fox.jpg") == (cwd / "data" / "fox.jpg", "./data")
    monkeypatch.delenv("NUMPYNERF_DATA")
    assert locate_data_file("fox.jpg") == (cwd / "data" / "fox.jpg", "./data")
    (cwd / "data" / "fox.jpg").unlink()
    assert locate_data_file("fox.jpg") == (None, None)


def test_find_errors_name_the_flag_or_variable(places, tmp_path, monkeypatch):
    expect_error(locate_data_file, "fox.jpg", "missing.jpg", "--image",
                 contains=["--image", "missing.jpg", "no such file"])
    expect_error(locate_data_file, "lego.npz", str(tmp_path), "--data", contains=["--data", "folder"])
    monkeypatch.setenv("NUMPYNERF_DATA", str(places[0] / "fox.jpg"))
    expect_error(locate_data_file, "fox.jpg", contains=["$NUMPYNERF_DATA", "not a folder"])

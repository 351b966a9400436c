"""Fixtures for every test: a private cache folder for prepared images. Shared helpers: tests/helpers.py."""
import os

import pytest


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory):
    """Blender folders cache their prepared arrays ($NUMPYNERF_CACHE, else ~/.cache): tests
    (and the demos they start) write theirs to a temporary folder instead."""
    old = os.environ.get("NUMPYNERF_CACHE")
    os.environ["NUMPYNERF_CACHE"] = str(tmp_path_factory.mktemp("numpynerf_cache"))
    yield
    if old is None:
        os.environ.pop("NUMPYNERF_CACHE", None)
    else:
        os.environ["NUMPYNERF_CACHE"] = old

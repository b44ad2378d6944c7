"""Test-session settings: computed model data is cached in the session's temporary folder, not
in the user's ``~/.cache/csa6d`` (csa6d.regions.cache_dir)."""
import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _cache_in_the_session_folder(tmp_path_factory):
    before = os.environ.get("CSA6D_CACHE_DIR")
    os.environ["CSA6D_CACHE_DIR"] = str(tmp_path_factory.mktemp("csa6d-cache"))
    yield
    if before is None:
        os.environ.pop("CSA6D_CACHE_DIR", None)
    else:
        os.environ["CSA6D_CACHE_DIR"] = before

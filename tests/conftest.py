"""Shared fixtures. Tolerances are stated where they are used, with why."""

import os
import tempfile
import warnings

import numpy as np
import pytest

from iictrl.studies.mds import MDSSettings


def _private_cache():
    """The suite's cache folder: IICTRL_CACHE_DIR if set, else the default
    one when it is private, else a folder of this user in the temporary
    folder (a machine whose ~/.cache is writable by others would otherwise
    run every test uncached, with a CacheWarning)."""
    if "IICTRL_CACHE_DIR" in os.environ:
        return
    from iictrl.backends import cache
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", cache.CacheWarning)
        if cache.cache_dir() is not None:
            return
    os.environ["IICTRL_CACHE_DIR"] = os.path.join(
        tempfile.gettempdir(), f"iictrl-test-cache-{os.getuid()}")


_private_cache()


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.fixture
def mds_settings():
    return MDSSettings()

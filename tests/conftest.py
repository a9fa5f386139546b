"""Shared fixtures. Tolerances are stated where they are used, with why."""

import numpy as np
import pytest

from iictrl.studies.mds import MDSSettings


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.fixture
def mds_settings():
    return MDSSettings()

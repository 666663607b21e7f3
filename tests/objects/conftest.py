"""Fixtures of the object-geometry tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.objects.meshes import DEXGRASPNET_MESHDATA
from ugg.reference_data import MISSING


@pytest.fixture
def dexgraspnet_meshdata() -> Path:
    if not DEXGRASPNET_MESHDATA.is_dir():
        pytest.skip(MISSING)
    return DEXGRASPNET_MESHDATA

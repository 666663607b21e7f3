"""Fixtures of the object-geometry tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.objects.meshes import DEXGRASPNET_MESHDATA


@pytest.fixture
def dexgraspnet_meshdata() -> Path:
    if not DEXGRASPNET_MESHDATA.is_dir():
        pytest.skip(f"DexGraspNet sample not found at {DEXGRASPNET_MESHDATA} (external data, read in place, never copied)")
    return DEXGRASPNET_MESHDATA

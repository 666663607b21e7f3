"""Where external reference data lies (never part of the repository, never downloaded).

The DexGraspNet sample (two objects and their grasps validated in Isaac Gym,
CC BY-NC 4.0) is for tests and calibration only. It is found by the
environment variable ``UGG_DEXGRASPNET_SAMPLE`` (a folder holding
``meshdata/`` and ``dataset/``) and nowhere else: an installed package has no
checkout to look beside. The test suite sets the variable to the
development checkout's ``../shared/data/dexgraspnet-sample`` when it is unset
and that folder exists (``tests/conftest.py``).
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "UGG_DEXGRASPNET_SAMPLE"

#: The one message for a missing sample (tests skip with it, benchmarks exit with it).
MISSING = (
    f"DexGraspNet sample not found: set {ENV_VAR} to the folder holding meshdata/ and dataset/ "
    "(external reference data, not in the repository)"
)


def dexgraspnet_sample() -> Path | None:
    """The sample folder named by ``$UGG_DEXGRASPNET_SAMPLE``, or ``None`` when unset or absent."""
    value = os.environ.get(ENV_VAR)
    if not value or not Path(value).is_dir():
        return None
    return Path(value)


#: For code that builds paths at import time: the folder, or a path that does not exist when unset.
DEXGRASPNET_SAMPLE = dexgraspnet_sample() or Path(f"<{ENV_VAR} is not set>")

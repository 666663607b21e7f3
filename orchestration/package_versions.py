"""Versions of this package and of the engines it drives, without importing them."""

from __future__ import annotations

from importlib import metadata

TRACKED_PACKAGES = (
    "ugg-pipeline",
    "torch",
    "ray",
    "sapien",
    "pybullet",
    "coacd",
    "trimesh",
    "pyarrow",
    "mcap",
    "gymnasium-robotics",
    "mujoco",
    "numpy",
)


def package_versions() -> dict[str, str]:
    versions = {}
    for name in TRACKED_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions

"""Ray runtime: attach to a cluster, or start an embedded one on loopback.

With an address (``--address`` or ``RAY_ADDRESS``) the caller's cluster is
used as it is. Without one, an embedded Ray is started that listens on
127.0.0.1 only: a Ray head on a network address lets anyone who reaches it run
code (DESIGN §6), and tests here must stay on loopback anyway.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

LOOPBACK = "127.0.0.1"
#: Ray registers its node under the machine's network address, and its servers
#: listen on every interface, unless this is "0" when ``ray`` is first imported
#: (``ray._private.ray_constants`` reads it then); with it, Ray uses 127.0.0.1,
#: its servers listen on loopback only, and it refuses other nodes.
_LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}


@dataclass(frozen=True)
class RaySession:
    address: str | None
    embedded: bool
    cpus: float
    #: The embedded instance's own temp folder (removed by ``stop_ray``), never the shared /tmp/ray.
    temp_dir: str | None = None


def cluster_address(explicit: str | None) -> str | None:
    """The cluster to attach to: the explicit one, else ``RAY_ADDRESS``, else none."""
    return explicit or os.environ.get("RAY_ADDRESS") or None


def start_ray(address: str | None, workers: int | None, log_level: int = logging.WARNING) -> RaySession:
    """Initialise Ray for this driver and describe the session.

    ``address=None`` starts a private embedded instance (``address="local"``,
    so a stale ``/tmp/ray/ray_current_cluster`` is never picked up), sized by
    ``workers`` CPUs, without dashboard, on loopback. ``log_level`` is the
    driver's Ray logger level: WARNING keeps Ray's start-up INFO lines out of a
    user's terminal.
    """
    if not address:
        os.environ.update(_LOOPBACK_ENV)  # before the first ``import ray`` of this process reads it
    import ray

    if ray.is_initialized():
        return RaySession(address=address, embedded=address is None, cpus=ray.cluster_resources().get("CPU", 0.0))
    if address:
        ray.init(address=address, log_to_driver=False, logging_level=log_level)
        return RaySession(address=address, embedded=False, cpus=ray.cluster_resources().get("CPU", 0.0))
    import tempfile

    from ray._private import ray_constants

    # Ray was imported before the variable was set (by the caller's code, or by a test module):
    # the constant the variable feeds is what Ray's address resolution reads at ``init``.
    ray_constants.ENABLE_RAY_CLUSTER = False
    cpus = workers or os.cpu_count() or 1
    # Short (Ray's socket paths have a length limit) and private: nothing of another Ray is read or touched.
    temp_dir = tempfile.mkdtemp(prefix="ugg-ray-", dir="/tmp" if os.path.isdir("/tmp") else None)
    ray.init(
        address="local",
        num_cpus=cpus,
        include_dashboard=False,
        log_to_driver=False,
        _node_ip_address=LOOPBACK,
        # The embedded mode is for one laptop: keep Ray's own overhead small.
        object_store_memory=512 * 1024 * 1024,
        _temp_dir=temp_dir,
        logging_level=log_level,
    )
    session = RaySession(address=None, embedded=True, cpus=float(cpus), temp_dir=temp_dir)
    where = sorted({node["NodeManagerAddress"] for node in ray.nodes()})
    if where != [LOOPBACK]:
        stop_ray(session)
        raise RuntimeError(f"the embedded Ray registered its node at {', '.join(where)}, not {LOOPBACK}; "
                           f"it would be reachable from the network, so it was stopped")
    return session


def stop_ray(session: RaySession) -> None:
    import ray

    if ray.is_initialized():
        ray.shutdown()
    if session.temp_dir:
        import shutil

        shutil.rmtree(session.temp_dir, ignore_errors=True)

"""Submitting a job to a loopback Ray head that the tests start (tests/orchestration/test_cluster.py)."""

import subprocess
import time


def submit_until_agent_ready(command: list[str], env: dict) -> subprocess.CompletedProcess:
    """Run ``ray job submit`` ``command``; "No available agent" is the head's job agent still starting,
    so ask again until a deadline a loaded 2-core machine meets (60 s was not enough there)."""
    deadline = time.monotonic() + 300
    while True:
        submit = subprocess.run(command, capture_output=True, text=True, timeout=900, env=env)
        if "No available agent" not in submit.stdout + submit.stderr or time.monotonic() > deadline:
            return submit
        time.sleep(3)

"""The one-node SLURM cluster the SLURM tests run on (scripts/slurm_cluster.sh start; .ci/run starts it), shared by
tests/test_slurm.py and tests/test_slurm_queue.py: whether it answers, the skip (or, under CI=true, the failure)
without it, and the fixture that releases the tests' requeued jobs at once."""

import os
import subprocess
import threading
from collections.abc import Iterator

import pytest


def sinfo() -> str | None:
    """The state of the cluster's node `localhost`, or None if no cluster answers within 5 s (sinfo retries for
    9 s when no controller runs)."""
    try:
        done = subprocess.run(["sinfo", "-h", "-n", "localhost", "-o", "%T"], capture_output=True, text=True,
                              timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout.strip() or None if done.returncode == 0 else None


NODE = sinfo()
NO_CLUSTER = ("no SLURM cluster with a node `localhost` answers (sinfo); start one with "
              "`sudo scripts/slurm_cluster.sh start` (and `... stop` after)")


def skip_without_cluster() -> None:
    """Called at a test module's top: without a cluster its tests skip, except under CI=true (the fixture fails)."""
    if NODE is None and os.environ.get("CI") != "true":
        pytest.skip(NO_CLUSTER, allow_module_level=True)


@pytest.fixture(scope="module")
def slurm_cluster() -> Iterator[str]:
    """The node's state, while requeued jobs of the tests are released as soon as SLURM holds them."""
    if NODE is None:  # under CI=true: .ci/run starts the cluster, so its absence is a failure
        pytest.fail(f"CI=true: {NO_CLUSTER}", pytrace=False)
    stop = threading.Event()
    releaser = threading.Thread(target=release_requeued_jobs, args=(stop,), daemon=True)
    releaser.start()
    yield NODE
    stop.set()
    releaser.join(timeout=10)


def release_requeued_jobs(stop: threading.Event) -> None:
    """SLURM holds a requeued job for 120 s (its begin time); release the tests' jobs at once."""
    while not stop.wait(1.0):
        listed = subprocess.run(["squeue", "-h", "-t", "PD", "-o", "%i|%r|%j"], capture_output=True, text=True)
        for line in listed.stdout.splitlines():
            job, reason, name = line.split("|")
            if reason == "BeginTime" and name == "launch":
                subprocess.run(["scontrol", "update", f"JobId={job}", "StartTime=now"], capture_output=True)

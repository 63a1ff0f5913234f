import os

# The suite checks exact values and files on the CPU, with or without a GPU in the machine: hide the GPUs from
# this process and from the runs it launches, before anything starts CUDA. The CUDA path has its own checks
# (tests/test_devices.py with torch.cuda faked, benchmarks/gpu_smoke.py on a real GPU). RDR_TEST_CUDA=1 keeps
# them visible.
if os.environ.get("RDR_TEST_CUDA") != "1":
    os.environ["CUDA_VISIBLE_DEVICES"] = ""

import pytest
from helpers import TINY, compose_config
from slurm_cluster import slurm_cluster  # noqa: F401 (the SLURM tests' fixture, for every module that marks it)


@pytest.fixture
def tiny():
    """Compose a tiny-budget config: tiny(*overrides)."""
    return lambda *overrides: compose_config(*TINY, *overrides)

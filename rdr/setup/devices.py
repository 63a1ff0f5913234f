"""Putting a run on its device: which GPU a job gets, CUDA's deterministic settings, and cleaning up after.

`device=auto` (or `cuda` without an index) on a GPU host takes a free *slot*: GPU g has `jobs_per_gpu` slots,
and slot s belongs to GPU s mod n_gpus, so parallel jobs spread over the GPUs before they share one. A slot
is an exclusive lock on a file, held for the job's lifetime and released by the OS if the process dies; it
works across the launcher's worker processes (joblib/loky workers cannot know their own index) and across
independent launches on one host. `launcher=local` caps its parallel jobs at the slot count (local_jobs).
"""

from __future__ import annotations

import fcntl
import gc
import os
import tempfile
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import IO

import torch

from rdr.config.schema import cpu_count

# cuBLAS reads it when it creates its first handle: with it, CUDA matmuls take the same reduction order on
# every rerun (NVIDIA's documented requirement for reproducible cuBLAS results).
CUBLAS_WORKSPACE = ":4096:8"
SLOT_DIR_ENV = "RDR_GPU_SLOT_DIR"  # where the slot locks live; default: a per-user folder in the temp dir
WAIT_S = 1.0  # between two looks for a free slot when every slot is taken


def set_cublas_workspace() -> None:
    """Set CUBLAS_WORKSPACE_CONFIG unless the user did, or CUDA already started (then it is too late)."""
    if "CUBLAS_WORKSPACE_CONFIG" not in os.environ and not torch.cuda.is_initialized():
        os.environ["CUBLAS_WORKSPACE_CONFIG"] = CUBLAS_WORKSPACE


def takes_a_slot(device: torch.device) -> bool:
    """A CUDA device without an index (device=auto or device=cuda): the run may go on any GPU."""
    return device.type == "cuda" and device.index is None


def local_jobs(device: str, jobs_per_gpu: int) -> int:
    """launcher=local's parallel jobs: one per core, and on CUDA at most jobs_per_gpu per usable GPU (every
    visible GPU for device=auto or cuda, the one named by cuda:N)."""
    if not str(device).startswith(("auto", "cuda")) or not torch.cuda.is_available():
        return cpu_count()
    gpus = torch.cuda.device_count() if device in ("auto", "cuda") else 1
    return max(1, min(cpu_count(), gpus * jobs_per_gpu))


def slot_directory() -> Path:
    default = Path(tempfile.gettempdir()) / f"rdr-gpu-slots-{os.getuid()}"
    return Path(os.environ.get(SLOT_DIR_ENV, default))


def _gpu_names(count: int) -> list[str]:
    """A name per visible GPU that is the same for every process on the host: its CUDA_VISIBLE_DEVICES
    entry (two SLURM jobs that each see one other GPU as cuda:0 then never share a slot), else its index."""
    visible = [v.strip() for v in os.environ.get("CUDA_VISIBLE_DEVICES", "").split(",") if v.strip()]
    names = visible if len(visible) >= count else [str(i) for i in range(count)]
    return ["".join(c if c.isalnum() or c in "-_" else "_" for c in name) for name in names[:count]]


def _try_lock(path: Path) -> IO | None:
    """The open, locked file, or None if another process holds the lock; the caller closes it."""
    handle = open(path, "a")  # noqa: SIM115 (held past this function)  "a": taking the lock modifies nothing
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return None
    return handle


@contextmanager
def gpu_slot(jobs_per_gpu: int, directory: Path | None = None) -> Iterator[int]:
    """Hold the first free slot for the block; yields its GPU index. Waits while every slot is taken."""
    count = torch.cuda.device_count()
    names = _gpu_names(count)
    directory = directory or slot_directory()
    directory.mkdir(parents=True, exist_ok=True)
    slots = [(s % count, directory / f"gpu{names[s % count]}.slot{s // count}.lock")
             for s in range(count * jobs_per_gpu)]
    said = False
    while True:
        for gpu, path in slots:
            handle = _try_lock(path)
            if handle is not None:
                try:
                    yield gpu
                finally:
                    fcntl.flock(handle, fcntl.LOCK_UN)
                    handle.close()
                return
        if not said:
            print(f"all {len(slots)} GPU slots ({jobs_per_gpu} per GPU, jobs_per_gpu) are taken; waiting "
                  f"for one (locks in {directory})", flush=True)
            said = True
        time.sleep(WAIT_S)


@contextmanager
def deterministic_cuda() -> Iterator[None]:
    """Deterministic CUDA kernels (warn, not fail, where an op has none). In torch 2.13 this also switches on
    inductor's deterministic mode for compile=true (no on-device benchmarking that can change the numerics;
    torch.use_deterministic_algorithms sets torch._inductor.config.deterministic). Undone after the block,
    so a CPU job in the same reused worker runs as it would alone."""
    before = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before[0], warn_only=before[1])


@contextmanager
def placed(device: torch.device, jobs_per_gpu: int) -> Iterator[torch.device]:
    """The device the run trains on, set up for the block: a CPU device as it is; a CUDA device made the
    current one, on a slot's GPU if it has no index, deterministic, and its cached memory freed afterwards
    (a reused launcher worker must not keep one job's memory while the next runs)."""
    if device.type != "cuda":
        yield device
        return
    with ExitStack() as stack:
        if takes_a_slot(device):
            device = torch.device("cuda", stack.enter_context(gpu_slot(jobs_per_gpu)))
        torch.cuda.set_device(device)
        stack.enter_context(deterministic_cuda())
        try:
            yield device
        finally:
            gc.collect()  # the job's tensors, so that their blocks return to the cache before it is emptied
            torch.cuda.empty_cache()

"""What a checkpoint costs at the paper's scale: a full 1M-transition Humanoid-v5 replay buffer.

    python benchmarks/checkpoint_cost.py [--capacity 1000000] [--new 50000] [--dir /tmp/ckpt]

Prints the time and disk of the first checkpoint (every chunk), of a later one after `--new` more
transitions (only the changed chunks), and of loading it back.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import torch

from rdr.buffer import ReplayBuffer

HUMANOID_OBS, HUMANOID_ACT = 348, 17


def fill(buffer: ReplayBuffer, start: int, count: int) -> None:
    """Write `count` synthetic transitions through the buffer's own bookkeeping, in slices."""
    for tensor in buffer.data.values():
        tensor[start : start + count] = torch.randn_like(tensor[start : start + count])
    for i in range(start, start + count, 1024):  # mark chunks dirty exactly as add() would
        buffer._dirty.add(i // 65_536)
    buffer.ptr = (start + count) % buffer.capacity
    buffer.size = min(max(buffer.size, start + count), buffer.capacity)


def disk(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 2**30


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capacity", type=int, default=1_000_000)
    parser.add_argument("--new", type=int, default=50_000)
    parser.add_argument("--dir", type=Path, default=Path("/tmp/rdr_checkpoint_cost"))
    args = parser.parse_args()
    shutil.rmtree(args.dir, ignore_errors=True)
    buffer = ReplayBuffer(HUMANOID_OBS, HUMANOID_ACT, args.capacity, torch.device("cpu"))
    memory = sum(t.numel() * t.element_size() for t in buffer.data.values()) / 2**30
    fill(buffer, 0, args.capacity - args.new)
    t0 = time.perf_counter()
    buffer.save(args.dir)
    first = time.perf_counter() - t0
    first_disk = disk(args.dir)
    fill(buffer, args.capacity - args.new, args.new)
    t0 = time.perf_counter()
    manifest = buffer.save(args.dir)
    ReplayBuffer.remove_unreferenced(args.dir, manifest)
    later = time.perf_counter() - t0
    t0 = time.perf_counter()
    ReplayBuffer(HUMANOID_OBS, HUMANOID_ACT, args.capacity, torch.device("cpu")).load(args.dir, manifest)
    load = time.perf_counter() - t0
    print(f"buffer in memory: {memory:.2f} GiB ({args.capacity} Humanoid-v5 transitions)")
    print(f"first checkpoint (all chunks): {first:.1f} s, {first_disk:.2f} GiB on disk")
    print(f"checkpoint after {args.new} more transitions: {later:.1f} s (changed chunks only), "
          f"{disk(args.dir):.2f} GiB on disk in all")
    print(f"loading it back: {load:.1f} s")
    shutil.rmtree(args.dir, ignore_errors=True)


if __name__ == "__main__":
    main()

"""What a checkpoint costs at the paper's scale: a full 1M-transition Humanoid-v5 replay buffer.

    python benchmarks/checkpoint_cost.py [--capacity 1000000] [--new 50000] [--dir /tmp/ckpt]

Goes through the loop's own path (rdr.storage.checkpoint.write, find, ReplayBuffer.load): hashed, fsynced chunks,
the previous checkpoint kept. Prints the time and disk of the first checkpoint (every chunk), of a later
one after `--new` more transitions (only the changed chunks, plus the previous checkpoint's copies of
them), of verifying it as a resume does (every chunk's SHA-256) and of loading it back.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import torch

from rdr.storage import checkpoint
from rdr.storage.buffer import CHUNK, ReplayBuffer
from rdr.storage.records import RunDirectory

HUMANOID_OBS, HUMANOID_ACT = 348, 17


def fill(buffer: ReplayBuffer, start: int, count: int) -> None:
    """Write `count` synthetic transitions through the buffer's own bookkeeping, in slices."""
    for tensor in buffer.data.values():
        tensor[start : start + count] = torch.randn_like(tensor[start : start + count])
    for i in range(start, start + count, 1024):  # mark chunks dirty exactly as add() would
        buffer._dirty.add(i // CHUNK)
    buffer.ptr = (start + count) % buffer.capacity
    buffer.size = min(max(buffer.size, start + count), buffer.capacity)


def disk(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 2**30


def timed(fn):
    """fn's result and its wall time; the CPU time (all threads) is printed beside it, since on a loaded
    machine the wall time mostly measures the share of the cores the process got."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, Seconds(time.perf_counter() - t0, time.process_time() - c0)


class Seconds:
    def __init__(self, wall: float, cpu: float) -> None:
        self.wall, self.cpu = wall, cpu

    def __format__(self, spec: str) -> str:
        return f"{self.wall:.1f} s (CPU {self.cpu:.1f} s)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capacity", type=int, default=1_000_000)
    parser.add_argument("--new", type=int, default=50_000)
    parser.add_argument("--dir", type=Path, default=Path("/tmp/rdr_checkpoint_cost"))
    args = parser.parse_args()
    shutil.rmtree(args.dir, ignore_errors=True)
    args.dir.mkdir(parents=True)
    run = RunDirectory(args.dir)
    identity, state = {"benchmark": "checkpoint_cost", "capacity": args.capacity}, {"agent": {}}
    buffer = ReplayBuffer(HUMANOID_OBS, HUMANOID_ACT, args.capacity, torch.device("cpu"))
    memory = sum(t.numel() * t.element_size() for t in buffer.data.values()) / 2**30
    fill(buffer, 0, args.capacity - args.new)
    _, first = timed(lambda: checkpoint.write(run, buffer, state, identity, step=args.capacity - args.new))
    first_disk = disk(args.dir)
    fill(buffer, args.capacity - args.new, args.new)
    _, later = timed(lambda: checkpoint.write(run, buffer, state, identity, step=args.capacity))
    newest, _ = checkpoint.read(run.checkpoint_path)
    previous, _ = checkpoint.read(run.previous_checkpoint_path)
    only_previous = ({e["file"]: e["bytes"] for e in previous["replay"]["chunks"].values()}.items()
                     - {e["file"]: e["bytes"] for e in newest["replay"]["chunks"].values()}.items())
    found, verify = timed(lambda: checkpoint.find(run, identity))
    fresh = ReplayBuffer(HUMANOID_OBS, HUMANOID_ACT, args.capacity, torch.device("cpu"))
    _, load = timed(lambda: fresh.load(run.replay_path, found.header["replay"]))
    assert all(torch.equal(fresh.data[k], buffer.data[k]) for k in buffer.FIELDS)
    print(f"buffer in memory: {memory:.2f} GiB ({args.capacity} Humanoid-v5 transitions)")
    print(f"first checkpoint (all chunks): {first}, {first_disk:.2f} GiB on disk")
    print(f"checkpoint after {args.new} more transitions: {later} (changed chunks only), "
          f"{disk(args.dir):.2f} GiB on disk in all, of which {sum(b for _, b in only_previous) / 2**30:.2f} GiB "
          f"are the previous checkpoint's copies of {len(only_previous)} changed chunk(s)")
    print(f"verifying it on resume (SHA-256 of every chunk): {verify}")
    print(f"loading it back: {load}")
    shutil.rmtree(args.dir, ignore_errors=True)


if __name__ == "__main__":
    main()

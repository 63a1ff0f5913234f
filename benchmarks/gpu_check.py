"""One short, prepared GPU check: the update time at N = 1 and N = 25 on CUDA, printed as one JSON summary.

    python benchmarks/gpu_check.py                     # about 1-3 minutes on an H100
    python benchmarks/gpu_check.py --updates 20 --out /tmp/gpu.json

Measures, on random HalfCheetah-shaped transitions (obs 17, act 6) in a CUDA replay buffer: TD3 (N = 1),
DARC + RDR and CAL + RDR (N = 2 and 25, when the algorithm exists), and N = 25 independent actor-critic pairs
(the CPU scaling probe). Each figure: warm-up updates, then `--repeats` chunks of `--updates` updates between
torch.cuda.synchronize() calls: ms per update median [min, max]. Also: with --compile, TD3 and DARC at N = 25
with compile=true (torch.compile of the update's objectives), and a check that the update makes no host
synchronisation (torch.cuda.set_sync_debug_mode). Needs torch, numpy and
omegaconf (rdr's imports), not Hydra or gymnasium. Without a CUDA device it says so and exits 0.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

OBS, ACT = 17, 6


def buffer(size: int, device: torch.device):
    from rdr.storage.buffer import ReplayBuffer

    buf = ReplayBuffer(OBS, ACT, size, device)
    for value in buf.data.values():
        value.normal_()
    buf.data["not_done"].fill_(1.0)
    buf.size = size
    return buf


def agent(name: str, n: int, beta: float, device: torch.device, compiled: bool = False):
    from rdr.algos import REGISTRY, EnvSpec

    spec = EnvSpec(OBS, ACT, np.ones(ACT, np.float32))
    if name == "pairs":
        from benchmarks.levers import IndependentPairs
        from rdr.config.schema import AlgoConfig

        a = IndependentPairs(spec, AlgoConfig(name="pairs", policy_freq=1), n, 0.0, device, 0)
    else:
        cls = REGISTRY[name]
        a = cls(spec, cls.config_class(name=name), n, beta, device, 0)
    if compiled:
        a.compile()
    return a


def sync() -> None:
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def measure(a, buf, updates: int, repeats: int, warm: int) -> dict:
    for _ in range(warm):
        a.update(buf)
    sync()
    ms = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(updates):
            a.update(buf)
        sync()
        ms.append((time.perf_counter() - t) / updates * 1e3)
    return {"ms_per_update": {"median": statistics.median(ms), "min": min(ms), "max": max(ms)},
            "updates_per_s": 1e3 / statistics.median(ms)}


def flops(a, buf) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        a.update(buf)
        a.update(buf)
    return counter.get_total_flops() / 2


def host_syncs(a, buf, updates: int = 4) -> int:
    """Synchronising CUDA calls the update makes (warnings from torch's sync debug mode)."""
    sync()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            for _ in range(updates):
                a.update(buf)
        finally:
            torch.cuda.set_sync_debug_mode("default")
    return sum("synchroniz" in str(w.message) for w in caught)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--updates", type=int, default=30)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--warm", type=int, default=10)
    p.add_argument("--large", type=int, default=25, help="the large actor count")
    p.add_argument("--device", default="cuda", help="cpu only to dry-run this script's logic")
    p.add_argument("--compile", action="store_true", help="also TD3 and DARC N = large with compile=true")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(json.dumps({"cuda": False, "message": "no CUDA device: nothing to measure (this check needs a GPU)"}))
        return 0
    from rdr.algos import REGISTRY

    device = torch.device(args.device)
    cuda = device.type == "cuda"
    big = args.large
    torch.manual_seed(0)
    buf = buffer(100_000, device)
    cases = [("td3", 1, 0.0, False)]
    for name in ("darc", "cal"):
        if name in REGISTRY:
            cases += [(name, 2, 0.001, False), (name, big, 0.001, False)]
    cases += [("pairs", big, 0.0, False)]
    if args.compile:
        cases += [("td3", 1, 0.0, True), ("darc", big, 0.001, True)]
    name_of_device = torch.cuda.get_device_name(0) if cuda else "cpu (dry run)"
    summary = {"cuda": cuda, "device": name_of_device, "torch": torch.__version__,
               "tf32_matmul": torch.backends.cuda.matmul.allow_tf32,
               "missing": [n for n in ("darc", "cal") if n not in REGISTRY], "results": {}}
    t0 = time.perf_counter()
    for name, n, beta, compiled in cases:
        key = f"{name} N={n}" + (" compiled" if compiled else "")
        a = None
        try:
            a = agent(name, n, beta, device, compiled)
            entry = measure(a, buf, args.updates if n < big else max(1, args.updates // 2), args.repeats, args.warm)
            entry["gflop_per_update"] = flops(a, buf) / 1e9
            entry["tflops"] = entry["gflop_per_update"] * entry["updates_per_s"] / 1e3
            if cuda:
                entry["host_syncs_in_4_updates"] = host_syncs(a, buf)
                entry["max_memory_gib"] = torch.cuda.max_memory_allocated() / 2**30
        except Exception as err:  # report and go on: one failing case must not lose the others
            entry = {"error": f"{type(err).__name__}: {err}"}
        summary["results"][key] = entry
        print(f"{key}: {entry}", file=sys.stderr, flush=True)
        del a
        if cuda:
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats()
    for name in ("darc", "cal"):
        two, many = summary["results"].get(f"{name} N=2", {}), summary["results"].get(f"{name} N={big}", {})
        if "ms_per_update" in two and "ms_per_update" in many:
            ratio = many["ms_per_update"]["median"] / two["ms_per_update"]["median"]
            summary[f"{name}_time_ratio_{big}_over_2"] = ratio
    summary["seconds"] = time.perf_counter() - t0
    text = json.dumps(summary, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

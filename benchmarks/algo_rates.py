"""The training-loop rate of every algorithm, as a ratio to the measured method it was priced as before.

rdr/config/rates.py holds reference env-steps/s measured on a quiet machine for TD3, DARC, CCEP and CMAES
(docs/performance.md); the other methods were priced as the one with the same update shape (CAL as DARC).
This runs each method's loop (rdr.loop.train.Trainer on HalfCheetah-v5 after learning starts, as
benchmarks/throughput.py's loop section) side by side with its base, round after round, and reports the
per-round ratio of env steps per CPU-second (on a loaded machine the CPU time measures the code, not the
scheduler; exact for one thread). rates.py's reference rate of a method is its base's measured rate times
that ratio.

    python -m benchmarks.algo_rates --threads 1 --rounds 3 --out /tmp/algo_rates.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from benchmarks.common import ProjectLoop, Series, fmt, load, machine, ratios, timed

# method -> (overrides, its base); actor counts are each method's default (CCEP and TEEN 5, the rest 2 or 1).
CASES = {
    "td3": (["algo=td3", "beta=0"], None),
    "sac": (["algo=sac", "beta=0"], "td3"),
    "darc": (["algo=darc"], None),
    "gd3": (["algo=gd3"], "darc"),
    "tddr": (["algo=tddr"], "darc"),
    "serda": (["algo=serda"], "darc"),
    "cal": (["algo=cal"], "darc"),
    "cal_reference": (["algo=cal_reference"], "darc"),
    "ccep": (["algo=ccep"], None),
    "teen": (["algo=teen"], "ccep"),
}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algos", default=",".join(CASES), help="comma-separated; each base is added if missing")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--chunk", type=int, default=300, help="env steps per timed chunk")
    p.add_argument("--start-steps", type=int, default=1000)
    p.add_argument("--warm", type=int, default=50, help="learning steps before timing")
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    names = args.algos.split(",")
    names = list(dict.fromkeys([base for n in names if (base := CASES[n][1])] + names))
    total = args.start_steps + args.warm + args.chunk * args.rounds + 10
    root = Path(tempfile.mkdtemp(prefix="algo-rates-"))
    loops = {}
    for name in names:
        t0 = time.perf_counter()
        loop = ProjectLoop([*CASES[name][0], "env=halfcheetah", f"threads={args.threads}"], total, args.start_steps,
                           root)
        loop.advance(args.start_steps + args.warm)
        loops[name] = loop
        print(f"built and warmed {name} in {time.perf_counter() - t0:.0f} s", flush=True)
    before = load()
    series = {name: Series(name) for name in names}
    for r in range(args.rounds):
        for name, loop in loops.items():
            series[name].chunks.append(timed(loop.advance, args.chunk))
        print(f"round {r + 1}/{args.rounds}, load {load()}: "
              + ", ".join(f"{n} {s.chunks[-1].cpu_rate:.1f}/CPU-s" for n, s in series.items()), flush=True)
    out = {"machine": machine(), "threads": args.threads, "rounds": args.rounds, "load_before": before,
           "load_after": load(), "cases": {}}
    print(f"\nenv-steps per CPU-second, HalfCheetah-v5, {args.threads} thread(s), load {before} -> {out['load_after']}")
    for name in names:
        entry = {"cpu_rate": series[name].summary()["cpu_rate"], "base": CASES[name][1]}
        line = f"  {name:14s} {fmt(entry['cpu_rate']):>24s}"
        if entry["base"]:
            entry["ratio"] = ratios(series[name], series[entry["base"]], cpu=True)
            line += f"   x {entry['base']}: {fmt(entry['ratio'], 3)}"
        out["cases"][name] = entry
        print(line)
    if args.out:
        args.out.write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()

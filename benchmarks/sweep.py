"""Sweep throughput: one 4-job sweep run by joblib (launcher=local: one job per core, threads=1) against the
same sweep run one job after another with 2 torch threads (the default basic launcher), interleaved.

    python -m benchmarks.sweep                       # 3 rounds of: joblib, serial threads=2 (+ the variants below)
    python -m benchmarks.sweep --modes joblib,serial2 --rounds 3 --total-steps 2000

Modes: joblib (launcher=local), serial2 (threads=2), serial1 (threads=1), serial2_spin (threads=2 with
GOMP_SPINCOUNT=300000: libgomp's own default spinning, which launch.py replaces by OMP_WAIT_POLICY=PASSIVE
when neither variable is set). Each sweep is `python launch.py -m ...` in a
fresh run_root under /tmp; the wall time covers the whole command (Hydra start-up, every job, evaluation).
CPU time is that of all the sweep's processes (RUSAGE_CHILDREN).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import REPO, fmt, load, stats

MODES = {
    "joblib": (["launcher=local"], {}),
    "serial2": (["threads=2"], {}),
    "serial1": (["threads=1"], {}),
    "serial2_spin": (["threads=2"], {"GOMP_SPINCOUNT": "300000"}),
}


def run_sweep(mode: str, root: Path, args) -> dict:
    overrides, env_extra = MODES[mode]
    seeds = ",".join(str(s) for s in range(args.jobs))
    cmd = [sys.executable, "launch.py", "-m", *overrides, f"algo={args.algo}", f"env={args.env}", f"beta={args.beta}",
           f"seed={seeds}", "budget=smoke", f"budget.total_steps={args.total_steps}",
           f"budget.start_steps={args.start_steps}", f"budget.eval_every={args.eval_every}",
           f"budget.final_window={args.eval_every}", "budget.eval_episodes=1",
           f"budget.checkpoint_every={args.total_steps}", "budget.log_every=1000", "progress=false",
           f"run_root={root}", f"sweep={mode}"]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")} | env_extra
    r0, w0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - w0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    results = [json.loads(p.read_text()) for p in sorted((root / mode).rglob("result.json"))]
    done = [r for r in results if r.get("status") == "completed"]
    if len(done) != args.jobs:
        raise RuntimeError(f"{mode}: {len(done)} of {args.jobs} jobs completed in {root / mode}")
    return {"wall": wall, "cpu": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime),
            "job_env_steps_per_s": [r["env_steps_per_s"] for r in done],
            "job_wall_s": [r["wall_time_s"] for r in done], "torch_threads": [r["torch_threads"] for r in done],
            "command": " ".join(cmd)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--modes", default="joblib,serial2", help=f"comma-separated, first is the numerator: {list(MODES)}")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--jobs", type=int, default=4)
    p.add_argument("--algo", default="td3")
    p.add_argument("--env", default="halfcheetah")
    p.add_argument("--beta", default="0")
    p.add_argument("--total-steps", type=int, default=2000)
    p.add_argument("--start-steps", type=int, default=500)
    p.add_argument("--eval-every", type=int, default=500)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    modes = args.modes.split(",")
    root = Path(tempfile.mkdtemp(prefix="rdr-sweep-bench-"))
    report = {"command": "python -m benchmarks.sweep " + " ".join(sys.argv[1:] if argv is None else argv),
              "load_start": load(), "runs": {m: [] for m in modes}, "loads": []}
    print(f"{report['command']}\nload average: {report['load_start']}; run roots under {root}", flush=True)
    for r in range(args.rounds):
        for mode in modes:  # ABAB
            before = load()
            out = run_sweep(mode, root / f"round{r}", args)
            out["load_before"], out["load_after"] = before, load()
            report["runs"][mode].append(out)
            print(f"  round {r + 1} {mode:16s} wall {out['wall']:6.1f} s, CPU {out['cpu']:6.1f} s, per-job env-steps/s "
                  f"{[round(x, 1) for x in out['job_env_steps_per_s']]}, load {before} -> {out['load_after']}",
                  flush=True)
    summary = {}
    first = modes[0]
    for mode in modes:
        runs = report["runs"][mode]
        summary[mode] = {"wall": stats([x["wall"] for x in runs]), "cpu": stats([x["cpu"] for x in runs])}
        line = f"  {mode:16s} wall {fmt(summary[mode]['wall'])} s, CPU {fmt(summary[mode]['cpu'])} s"
        if mode != first:
            speed = stats([b["wall"] / a["wall"] for a, b in zip(report["runs"][first], runs)])
            summary[mode][f"{first}_speedup"] = speed
            line += f"; {first} is {fmt(speed, 2)}x faster (wall, per round)"
        print(line)
    report["summary"] = summary
    report["load_end"] = load()
    print(f"load average at the end: {report['load_end']}")
    if args.out:
        args.out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()

"""Throughput of the project's training loop next to Stable-Baselines3's TD3, ensemble scaling, and levers.

    pip install -e ".[bench]"                                   # Stable-Baselines3, for this benchmark only
    python -m benchmarks.throughput --quick                     # a few minutes
    python -m benchmarks.throughput --out /tmp/throughput.json  # the full run (tens of minutes)
    python -m benchmarks.throughput --sections loop --threads 2 --rounds 5

Sections (--sections, comma-separated; default: all but `env` in --quick, all otherwise):

  matmul   plain GEMM GFLOP/s at the update's shapes (mm 256x256x256, bmm of N such): the roofline
  loop     env-steps/s after learning starts, on HalfCheetah-v5, interleaved round by round:
           the project's TD3 (rdr.loop.train.Trainer on a composed config), SB3's TD3 (matched hyperparameters),
           DARC + RDR (2 actors), CCEP (5 actors), CMAES (10 actors), TD3 with compile=true (--compile)
  scaling  N = 1, 2, 5, 10, 25 actor-critic pairs: the batched ensemble against a loop of nn.Modules
  levers   one agent update per variant, interleaved: the code as is (fused Adam) against for-loop and
           foreach Adam, backward() in the actor step, threads 1 vs 2, the opt-in torch.compile (--compile)
  acting   per-env-step overhead: env.step, act() (TD3, DARC's critic-scored select, CCEP), buffer add
  env      launcher-level settings in fresh processes: glibc malloc thresholds, OMP_WAIT_POLICY
  storage  replay memory per transition now and with each observation stored once

Every figure is repeated (--rounds) and reported as median [min, max]; ratios are per round, between chunks
that ran next to each other. Rates are wall-clock; "per CPU-s" rates divide by the process's user + system
time instead, which on a loaded machine measures the code rather than the scheduler (exact for 1 thread).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from benchmarks.common import (
    REPO,
    ProjectLoop,
    SB3Loop,
    Series,
    capture_gemms,
    flops_of,
    fmt,
    gemm_replay,
    interleave,
    load,
    machine,
    random_buffer,
    ratios,
    stats,
    timed,
)

ENV = "HalfCheetah-v5"
OBS, ACT = 17, 6  # HalfCheetah-v5
SCALING_N = (1, 2, 5, 10, 25)
MALLOC = {"MALLOC_MMAP_THRESHOLD_": "33554432", "MALLOC_TRIM_THRESHOLD_": "1073741824",
          "MALLOC_TOP_PAD_": "67108864"}


def log(*parts: object) -> None:
    print(*parts, flush=True)


# ----- matmul roofline --------------------------------------------------------------------------------------
def gemm_rate(n: int, reps: int) -> dict:
    """GFLOP/s of [n, 256, 256] @ [n, 256, 256] (n = 1: torch.mm), wall and per CPU-s, best of 5."""
    x, w = torch.randn(n, 256, 256), torch.randn(n, 256, 256)
    out = torch.empty(n, 256, 256)
    op = (lambda k: [torch.mm(x[0], w[0], out=out[0]) for _ in range(k)]) if n == 1 else \
        (lambda k: [torch.bmm(x, w, out=out) for _ in range(k)])
    op(5)
    flop = 2 * n * 256**3
    chunks = [timed(op, reps) for _ in range(5)]
    return {"n": n, "gflops_wall": max(c.rate for c in chunks) * flop / 1e9,
            "gflops_cpu": max(c.cpu_rate for c in chunks) * flop / 1e9}


def section_matmul(args) -> dict:
    out = {}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        out[threads] = {n: gemm_rate(n, max(4, 200 // n)) for n in (1, 25)}
        for n, r in out[threads].items():
            log(f"  matmul n={n:2d} threads={threads}: {r['gflops_wall']:.1f} GFLOP/s wall, "
                f"{r['gflops_cpu']:.1f} GFLOP per CPU-s")
    torch.set_num_threads(args.threads)
    return out


# ----- the training loops -----------------------------------------------------------------------------------
def loop_cases(args, root: Path):
    """name -> (object with advance(k), steps per chunk). Built in order; each is warmed past start_steps."""
    s, k, r = args.start_steps, args.chunk, args.rounds
    from benchmarks.levers import LEVERS

    total = s + args.warm + k * r + 10  # the buffer holds every transition, as in a run of this length
    cases = {}
    specs = {"td3": ["algo=td3", "env=halfcheetah", "beta=0"],
             "darc_rdr": ["algo=darc", "env=halfcheetah", "beta=0.001"],
             "ccep5": ["algo=ccep", "env=halfcheetah", "n_actors=5", "beta=0.001"]}
    for name in args.loop_cases:
        t0 = time.perf_counter()
        if name == "sb3_td3":
            obj = SB3Loop(ENV, total, s)
            obj.advance(s + args.warm)
            cases[name] = (obj, k)
        elif name == "cmaes10":
            # A generation is 10 episodes; its gradient phase (1 critic + 5 actor steps per env step of the
            # generation) runs at its end. Episodes of L steps keep a generation short; the per-env-step cost is
            # the same for any L (the ES ask/tell, per generation, weighs a little more for short episodes).
            ep = args.cmaes_episode
            start = (s // ep) * ep
            gen = 10 * ep
            obj = ProjectLoop(["algo=cmaes", "env=halfcheetah", "beta=0.001", f"env.max_episode_steps={ep}"],
                              start + gen * (r + 2) + 10, start, root)
            obj.advance(start + gen)  # random start steps, then generation 1 and its gradient phase
            assert obj.agent.es.generation >= 1, "cmaes warm-up did not finish a generation"
            cases[name] = (obj, gen)
        else:  # "td3", or "td3+compiled": a case of `specs` with a lever of benchmarks/levers.py
            base, _, lever = name.partition("+")
            obj = ProjectLoop(specs[base], total, s, root, LEVERS[lever] if lever else None)
            obj.advance(s + args.warm)
            cases[name] = (obj, k)
        log(f"  built and warmed {name} in {time.perf_counter() - t0:.0f} s (step {obj.step})")
    return cases


def loop_costs() -> dict[str, dict]:
    """Per update (CMAES: per env step of a generation = 1 critic + 5 actor steps), at the loop's shapes:
    matmul FLOPs, and the CPU time of the same matmuls replayed as plain kernel calls (the matmul floor)."""
    from benchmarks.common import compose
    from rdr.algos import EnvSpec, agent_class
    from rdr.run.lifecycle import to_config

    buf = random_buffer(OBS, ACT, 4096)
    spec = EnvSpec(OBS, ACT, np.ones(ACT, np.float32))
    steps = {}
    for name, overrides, n in (("td3", ["algo=td3", "beta=0"], 1), ("darc_rdr", ["algo=darc"], 2),
                               ("ccep5", ["algo=ccep"], 5)):
        cfg = to_config(compose(*overrides, "env=halfcheetah"))
        agent = agent_class(cfg.algo.name)(spec, cfg.algo, n, cfg.beta, torch.device("cpu"), 0)
        steps[name] = (lambda a=agent: [a.update(buf) for _ in range(2)], 2)
    cfg = to_config(compose("algo=cmaes", "env=halfcheetah"))
    cm = agent_class("cmaes")(spec, cfg.algo, 10, cfg.beta, torch.device("cpu"), 0)
    steps["cmaes10"] = (lambda: [cm.learner.critic_step(buf)] + [cm.learner.actor_step(buf) for _ in range(5)], 1)
    sb3 = SB3Loop(ENV, 2000, 100)
    sb3.advance(400)
    steps["sb3_td3"] = (lambda: sb3.update(2), 2)
    out = {}
    for name, (fn, per) in steps.items():
        fn()
        floor = gemm_replay(capture_gemms(fn))
        out[name] = {"flops": flops_of(fn) / per, "gemm_cpu_s": floor["seconds_cpu"] / per}
    return out


def cost_of(costs: dict[str, dict], case: str) -> dict:
    """A lever keeps its base's matmuls."""
    return costs.get(case, costs[case.partition("+")[0]])


def section_loop(args, root: Path) -> dict:
    log(f"  load before: {load()}")
    cases = loop_cases(args, root)
    costs = loop_costs()
    log("  per update: " + ", ".join(f"{k} {v['flops'] / 1e9:.3f} GFLOP, matmul floor {1e3 * v['gemm_cpu_s']:.1f} ms"
                                    for k, v in costs.items()))
    before = load()

    def progress(r: int) -> None:
        log(f"  round {r + 1}/{args.rounds} done, load {load()}: "
            + ", ".join(f"{n} {s.chunks[-1].rate:.1f}/s" for n, s in series.items()))

    series: dict[str, Series] = {name: Series(name) for name in cases}
    for r in range(args.rounds):
        for name, (obj, k) in cases.items():
            series[name].chunks.append(timed(obj.advance, k))
        progress(r)
    after = load()
    base = series.get("sb3_td3")
    result = {"load_before": before, "load_after": after, "costs": costs, "cases": {}}
    log(f"\n  env-steps/s after learning starts ({ENV}, threads={args.threads}, load {before} -> {after})")
    log(f"  {'case':20s} {'steps/s wall':>24s} {'steps per CPU-s':>24s} {'x SB3 (wall)':>22s} "
        f"{'x SB3 (CPU)':>22s} {'GFLOP/CPU-s':>12s} {'matmul share':>12s} {'floor x SB3':>12s}")
    for name, s in series.items():
        entry = s.summary()
        if base is not None:
            entry["vs_sb3"] = ratios(s, base)
            entry["vs_sb3_cpu"] = ratios(s, base, cpu=True)
        cost = cost_of(costs, name)
        entry["gflops_per_cpu_s"] = entry["cpu_rate"]["median"] * cost["flops"] / 1e9
        entry["matmul_share"] = entry["cpu_rate"]["median"] * cost["gemm_cpu_s"]  # of the loop's CPU time
        # The best this case could do against SB3's measured rate if its updates cost only their matmuls.
        entry["matmul_floor_vs_sb3_cpu"] = (1 / cost["gemm_cpu_s"]) / base.summary()["cpu_rate"]["median"] \
            if base is not None else None
        result["cases"][name] = entry
        vs = fmt(entry["vs_sb3"], 2) if base is not None else "-"
        vsc = fmt(entry["vs_sb3_cpu"], 2) if base is not None else "-"
        floor = f"{entry['matmul_floor_vs_sb3_cpu']:.2f}" if base is not None else "-"
        log(f"  {name:20s} {fmt(entry['rate']):>24s} {fmt(entry['cpu_rate']):>24s} {vs:>22s} {vsc:>22s} "
            f"{entry['gflops_per_cpu_s']:12.1f} {entry['matmul_share']:12.2f} {floor:>12s}")
    return result


# ----- scaling: batched ensemble against a loop of nn.Modules -------------------------------------------------
def section_scaling(args) -> dict:
    from benchmarks.levers import IndependentPairs, LoopPairs
    from rdr.algos import EnvSpec
    from rdr.config.schema import AlgoConfig

    spec = EnvSpec(OBS, ACT, np.ones(ACT, np.float32))
    cfg = AlgoConfig(name="pairs", policy_freq=1)
    buf = random_buffer(OBS, ACT, 20_000)
    result = {}
    log(f"  load before: {load()}")
    for n in SCALING_N:
        torch.manual_seed(0)
        variants = {"batched": IndependentPairs(spec, cfg, n, 0.0, torch.device("cpu"), 0)}  # fused Adam
        bound = variants["batched"].max_action
        variants["loop"] = LoopPairs(n, OBS, ACT, list(cfg.hidden), bound, cfg)
        variants["loop+fused"] = LoopPairs(n, OBS, ACT, list(cfg.hidden), bound, cfg, fused=True)
        fb = flops_of(lambda b=variants["batched"]: b.update(buf))
        fl = flops_of(lambda lp=variants["loop"]: lp.update(buf))
        units = max(2, args.scaling_updates // n)
        for v in variants.values():
            for _ in range(2):
                v.update(buf)
        before = load()
        series = interleave({k: (lambda u, v=v: [v.update(buf) for _ in range(u)], units) for k, v in variants.items()},
                            args.rounds)
        gemm = gemm_rate(n, max(4, 100 // n))
        floor = gemm_replay(capture_gemms(lambda b=variants["batched"]: b.update(buf)))
        entry = {"flops_per_update": fb, "flops_loop": fl, "load_before": before, "load_after": load(),
                 "gemm": gemm, "gemm_replay_cpu_s": floor["seconds_cpu"],
                 "ceiling_updates_per_cpu_s": 1 / floor["seconds_cpu"]}
        for k, sr in series.items():
            entry[k] = sr.summary()
            entry[k]["gflops_cpu"] = entry[k]["cpu_rate"]["median"] * (fl if k.startswith("loop") else fb) / 1e9
        for a, b in (("batched", "loop"), ("batched", "loop+fused")):
            entry[f"{a} / {b}"] = ratios(series[a], series[b])
            entry[f"{a} / {b} (CPU)"] = ratios(series[a], series[b], cpu=True)
        result[n] = entry
        log(f"  N={n:2d}: {fb / 1e9:6.2f} GFLOP/update (loop {fl / 1e9:.2f}); matmul-only replay "
            f"{1e3 * floor['seconds_cpu']:.1f} ms/update = ceiling {entry['ceiling_updates_per_cpu_s']:.2f} per CPU-s; "
            f"load {before} -> {entry['load_after']}")
        for k in series:
            log(f"      {k:14s} updates/s {fmt(entry[k]['rate'], 2)}, per CPU-s {fmt(entry[k]['cpu_rate'], 2)} "
                f"({entry[k]['gflops_cpu']:.1f} GFLOP per CPU-s), sys share {entry[k]['sys_share']['median']:.2f}")
        for a, b in (("batched", "loop"), ("batched", "loop+fused")):
            log(f"      {a} / {b}: {fmt(entry[f'{a} / {b}'], 2)} (per CPU-s {fmt(entry[f'{a} / {b} (CPU)'], 2)})")
        del variants
    return result


# ----- levers on one update ------------------------------------------------------------------------------------
def make_agent(name: str, n: int, beta: float, lever: str | None):
    from benchmarks.common import compose
    from benchmarks.levers import LEVERS
    from rdr.algos import EnvSpec, agent_class
    from rdr.run.lifecycle import to_config

    cfg = to_config(compose(f"algo={name}", "env=halfcheetah"))
    torch.manual_seed(0)
    agent = agent_class(name)(EnvSpec(OBS, ACT, np.ones(ACT, np.float32)), cfg.algo, n, beta,
                              torch.device("cpu"), 0)
    if lever:
        LEVERS[lever](agent)
    return agent


def same_numbers(name: str, n: int, beta: float, lever: str, buf, steps: int = 10) -> float:
    """Max |difference| of every parameter after `steps` updates with identical RNG, lever vs unchanged."""
    agents = [make_agent(name, n, beta, None), make_agent(name, n, beta, lever)]
    for agent in agents:
        torch.manual_seed(1)
        for _ in range(steps):
            agent.update(buf)
    pa = [p for m in (agents[0].actors, agents[0].critics) for p in m.parameters()]
    pb = [p for m in (agents[1].actors, agents[1].critics) for p in m.parameters()]
    return max((a - b).abs().max().item() for a, b in zip(pa, pb))


def section_levers(args) -> dict:
    buf = random_buffer(OBS, ACT, 20_000)
    result = {}
    compiled = ["compiled"] if args.compile else []
    groups = [("td3", 1, 0.0, ["forloop", "foreach", "backward", *compiled]),
              ("darc", 2, 0.001, ["forloop", "backward"])]
    for name, n, beta, levers in groups:
        log(f"  {name}: building variants (load {load()})")
        agents = {"as is": make_agent(name, n, beta, None)}
        for lever in levers:
            t0 = time.perf_counter()
            agents[lever] = make_agent(name, n, beta, lever)
            for _ in range(3):
                agents[lever].update(buf)
            if lever.startswith("compiled"):
                log(f"    {lever}: compiled in {time.perf_counter() - t0:.0f} s")
        for agent in agents.values():
            for _ in range(3):
                agent.update(buf)
        before = load()
        series = interleave({k: (lambda u, a=a: [a.update(buf) for _ in range(u)], args.lever_updates)
                             for k, a in agents.items()}, args.rounds)
        entry = {"load_before": before, "load_after": load(), "variants": {}}
        for lever, s in series.items():
            e = s.summary()
            if lever != "as is":
                e["speedup"] = ratios(s, series["as is"])
                e["speedup_cpu"] = ratios(s, series["as is"], cpu=True)
                e["max_abs_diff_after_10_updates"] = same_numbers(name, n, beta, lever, buf)
            entry["variants"][lever] = e
            extra = (f"  x as-is {fmt(e['speedup'], 3)} (per CPU-s {fmt(e['speedup_cpu'], 3)}); "
                     f"max|diff| after 10 updates {e['max_abs_diff_after_10_updates']:.3g}") if lever != "as is" else ""
            log(f"    {name} {lever:14s} updates/s {fmt(e['rate'])}, per CPU-s {fmt(e['cpu_rate'])}{extra}")
        result[name] = entry
    # Threads per process: the same agent, switching torch's intra-op threads between chunks.
    agent = make_agent("td3", 1, 0.0, None)
    for _ in range(3):
        agent.update(buf)

    def at(threads: int):
        def run(u: int) -> None:
            torch.set_num_threads(threads)
            for _ in range(u):
                agent.update(buf)
        return run

    before = load()
    series = interleave({"threads=1": (at(1), args.lever_updates), "threads=2": (at(2), args.lever_updates)},
                        args.rounds)
    torch.set_num_threads(args.threads)
    entry = {k: s.summary() for k, s in series.items()}
    entry["ratio_2_over_1"] = ratios(series["threads=2"], series["threads=1"])
    entry["load_before"], entry["load_after"] = before, load()
    result["threads"] = entry
    log(f"  td3 threads=1 updates/s {fmt(entry['threads=1']['rate'])}, threads=2 {fmt(entry['threads=2']['rate'])}: "
        f"2/1 = {fmt(entry['ratio_2_over_1'], 2)} (load {before} -> {entry['load_after']})")
    return result


# ----- acting overhead -------------------------------------------------------------------------------------------
def section_acting(args) -> dict:
    from rdr.envs import make_env

    env = make_env(ENV, 0, None, None)
    obs, _ = env.reset(seed=0)
    buf = random_buffer(OBS, ACT, 20_000)
    buf.size, buf.ptr = 10_000, 10_000
    per = args.acting_calls
    out = {}

    def per_call_us(fn) -> dict:
        fn(20)
        chunks = [timed(fn, per) for _ in range(args.rounds)]
        return {"wall_us": stats([1e6 / c.rate for c in chunks]), "cpu_us": stats([1e6 / c.cpu_rate for c in chunks])}

    act = np.zeros(ACT, np.float32)
    out["env.step"] = per_call_us(lambda k: [env.step(act) for _ in range(k)])
    out["buffer.add"] = per_call_us(lambda k: [buf.add(obs, act, 0.0, obs, False) for _ in range(k)])
    out["buffer.sample(1x256)"] = per_call_us(lambda k: [buf.sample(1, 256) for _ in range(k)])
    for name, n, beta in (("td3", 1, 0.0), ("darc", 2, 0.001), ("ccep", 5, 0.001)):
        agent = make_agent(name, n, beta, None)
        out[f"{name}.act"] = per_call_us(lambda k, a=agent: [a.act(obs, True) for _ in range(k)])
        fast = make_agent(name, n, beta, "fast_act") if name != "ccep" else None
        if fast is not None:
            out[f"{name}.act (fast_act)"] = per_call_us(lambda k, a=fast: [a.act(obs, True) for _ in range(k)])
    for key, v in out.items():
        log(f"  {key:24s} {fmt(v['cpu_us'], 0)} us per CPU, {fmt(v['wall_us'], 0)} us wall")
    return out


# ----- launcher-level settings in fresh processes --------------------------------------------------------------
def child(spec: str, threads: int, updates: int) -> None:
    """One measurement in this (fresh) process, printed as one JSON line: `--child td3` or `--child pairs25`."""
    torch.set_num_threads(threads)
    buf = random_buffer(OBS, ACT, 20_000)
    if spec.startswith("pairs"):
        from benchmarks.levers import IndependentPairs
        from rdr.algos import EnvSpec
        from rdr.config.schema import AlgoConfig

        n = int(spec[5:])
        agent = IndependentPairs(EnvSpec(OBS, ACT, np.ones(ACT, np.float32)), AlgoConfig(name="pairs", policy_freq=1),
                                 n, 0.0, torch.device("cpu"), 0)
    else:
        agent = make_agent(spec, 2 if spec == "darc" else 1, 0.001 if spec == "darc" else 0.0, None)
    for _ in range(5):
        agent.update(buf)
    c = timed(lambda k: [agent.update(buf) for _ in range(k)], updates)
    print(json.dumps({"rate": c.rate, "cpu_rate": c.cpu_rate, "sys_share": c.sys_share, "wall": c.wall}))


def section_env(args) -> dict:
    variants = {"default": {}, "malloc": MALLOC, "omp_passive": {"OMP_WAIT_POLICY": "PASSIVE"},
                "malloc+omp_passive": {**MALLOC, "OMP_WAIT_POLICY": "PASSIVE"},
                "gomp_spincount_10k": {"GOMP_SPINCOUNT": "10000"}}
    clean = {e: v for e, v in os.environ.items() if not e.startswith(("MALLOC_", "OMP_WAIT", "GOMP_"))}
    result = {}
    sizes = {"td3": args.lever_updates * 2, "pairs25": max(3, args.lever_updates // 8)}
    for spec, updates in ((s, sizes[s]) for s in args.env_specs):
        for threads in (1, 2):
            names = list(variants) if threads == 2 else ["default", "malloc"]
            runs: dict[str, list[dict]] = {k: [] for k in names}
            before = load()
            for _ in range(args.rounds):  # ABAB over fresh processes
                for k in names:
                    cmd = [sys.executable, "-m", "benchmarks.throughput", "--child", spec, "--threads", str(threads),
                           "--child-updates", str(updates)]
                    proc = subprocess.run(cmd, env={**clean, **variants[k]}, cwd=REPO, capture_output=True, text=True,
                                          check=True)
                    runs[k].append(json.loads(proc.stdout.strip().splitlines()[-1]))
            entry = {"load_before": before, "load_after": load(), "env": {k: variants[k] for k in names}}
            for k, rs in runs.items():
                e = {key: stats([r[key] for r in rs]) for key in ("rate", "cpu_rate", "sys_share")}
                extra = ""
                if k != "default":
                    for key in ("rate", "cpu_rate"):
                        e[f"speedup_{key}"] = stats([a[key] / b[key] for a, b in zip(rs, runs["default"])])
                    extra = (f", x default {fmt(e['speedup_rate'], 3)} "
                             f"(per CPU-s {fmt(e['speedup_cpu_rate'], 3)})")
                entry[k] = e
                log(f"  {spec} threads={threads} {k:20s} updates/s {fmt(e['rate'], 2)}, per CPU-s "
                    f"{fmt(e['cpu_rate'], 2)}, sys share {fmt(e['sys_share'], 2)}{extra}")
            log(f"    (load {before} -> {entry['load_after']})")
            result[f"{spec}/threads={threads}"] = entry
    return result


# ----- replay memory ---------------------------------------------------------------------------------------------
def section_storage(args) -> dict:
    """Bytes per transition now (obs and next_obs both stored) and with each observation stored once
    (next_obs read at the next index; the last observation of each episode kept in a side table)."""
    dims = {"halfcheetah": (17, 6, 1000), "hopper": (11, 3, 1000), "walker2d": (17, 6, 1000),
            "humanoid": (348, 17, 1000), "ant_nav": None}
    from rdr.envs import make_env

    out = {}
    for name, d in dims.items():
        if d is None:
            try:
                from benchmarks.common import compose

                cfg = compose(f"env={name}")
                env = make_env(cfg.env.id, 0, cfg.env.max_episode_steps, cfg.env.task_mode, **dict(cfg.env.kwargs))
                d = (env.observation_space.shape[0], env.action_space.shape[0], env.spec.max_episode_steps or 1000)
            except Exception as err:  # an optional task whose assets are missing is not worth failing for
                log(f"  {name}: skipped ({err})")
                continue
        o, a, horizon = d
        now = 4 * (2 * o + a + 2)
        once = 4 * (o + a + 2) + 4 * o / horizon + 8 / horizon  # + one side-table row per episode
        out[name] = {"obs": o, "act": a, "bytes_now": now, "bytes_once": once, "saving": 1 - once / now,
                     "gib_1m_now": now * 1e6 / 2**30, "gib_1m_once": once * 1e6 / 2**30}
        log(f"  {name:12s} obs {o:3d} act {a:2d}: {now:5d} B/transition now, {once:7.1f} stored once "
            f"(-{100 * (1 - once / now):.0f}%); 1M transitions {out[name]['gib_1m_now']:.2f} -> "
            f"{out[name]['gib_1m_once']:.2f} GiB")
    return out


# ----- main ----------------------------------------------------------------------------------------------------------
SECTIONS = ("matmul", "loop", "scaling", "levers", "acting", "env", "storage")
LOOP_CASES = ("td3", "sb3_td3", "darc_rdr", "ccep5", "cmaes10", "td3+forloop")


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="a few minutes: fewer and shorter chunks, no `env` section")
    p.add_argument("--sections", default=None, help=f"comma-separated subset of {','.join(SECTIONS)}")
    p.add_argument("--threads", type=int, default=1,
                   help="torch intra-op threads (2 collapse on a loaded machine unless OMP_WAIT_POLICY=PASSIVE)")
    p.add_argument("--rounds", type=int, default=None, help="repeats of every figure (>= 3; quick 3, full 5)")
    p.add_argument("--chunk", type=int, default=None, help="env steps per loop chunk (quick 100, full 300)")
    p.add_argument("--start-steps", type=int, default=None, help="random steps before learning (quick 1000, full 5000)")
    p.add_argument("--warm", type=int, default=50, help="learning steps before the first timed chunk")
    p.add_argument("--cmaes-episode", type=int, default=None, help="CMAES episode length (quick 10, full 100)")
    p.add_argument("--loop-cases", default=",".join(LOOP_CASES))
    p.add_argument("--scaling-updates", type=int, default=None, help="updates per chunk at N = 1 (divided by N)")
    p.add_argument("--lever-updates", type=int, default=None)
    p.add_argument("--acting-calls", type=int, default=None)
    p.add_argument("--env-specs", default="td3,pairs25", help="what the `env` section measures in fresh processes")
    p.add_argument("--compile", action="store_true", help="include torch.compile in `levers` (minutes to compile)")
    p.add_argument("--out", type=Path, default=None, help="write every number as JSON here")
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    p.add_argument("--child-updates", type=int, default=50, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    q = args.quick
    defaults = {"rounds": 3 if q else 5, "chunk": 100 if q else 300, "start_steps": 1000 if q else 5000,
                "cmaes_episode": 10 if q else 100, "scaling_updates": 50 if q else 150,
                "lever_updates": 30 if q else 80, "acting_calls": 500 if q else 2000}
    for key, value in defaults.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.sections is None:
        args.sections = [s for s in SECTIONS if not (q and s == "env")]
    else:
        args.sections = args.sections.split(",")
        unknown = set(args.sections) - set(SECTIONS)
        if unknown:
            p.error(f"unknown sections {sorted(unknown)}; choose from {SECTIONS}")
    args.loop_cases = args.loop_cases.split(",")
    args.env_specs = args.env_specs.split(",")
    if args.compile and "td3+compiled" not in args.loop_cases:
        args.loop_cases.append("td3+compiled")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse(argv)
    torch.set_num_threads(args.threads)
    if args.child:
        child(args.child, args.threads, args.child_updates)
        return
    command = "python -m benchmarks.throughput " + " ".join(sys.argv[1:] if argv is None else argv)
    report = {"command": command, "machine": machine(), "load_start": load(), "started": time.strftime("%F %T"),
              "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}}
    log(f"{command}\nmachine: {report['machine']}\nload average (1, 5, 15 min): {report['load_start']}")
    root = Path(tempfile.mkdtemp(prefix="rdr-throughput-"))
    funcs = {"matmul": section_matmul, "loop": lambda a: section_loop(a, root), "scaling": section_scaling,
             "levers": section_levers, "acting": section_acting, "env": section_env, "storage": section_storage}
    failed = []
    for name in args.sections:
        t0 = time.perf_counter()
        log(f"\n== {name} ==")
        try:
            report[name] = funcs[name](args)
        except Exception:  # one broken section (e.g. a config edited mid-run) must not lose the others
            failed.append(name)
            report[name] = {"error": traceback.format_exc()}
            log(report[name]["error"])
        log(f"  ({name}: {time.perf_counter() - t0:.0f} s)")
        report["load_end"] = load()
        if args.out:  # after every section, so a long run keeps what it measured
            args.out.write_text(json.dumps(report, indent=1, default=str))
    log(f"\nload average at the end: {report['load_end']}")
    if args.out:
        log(f"wrote {args.out}")
    if failed:
        raise SystemExit(f"sections failed: {failed}")


if __name__ == "__main__":
    main()

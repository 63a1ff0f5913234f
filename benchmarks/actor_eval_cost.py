"""What scoring every actor alone costs at an evaluation (rdr/recording/actor_eval.py), next to the rule's evaluation
and the training between two evaluations, as the actor count grows; or its share of one real run.

    python benchmarks/actor_eval_cost.py --algo darc --actors 2 5 10 25 --threads 1
    python benchmarks/actor_eval_cost.py --run [OVERRIDES...]     # e.g. the demo: no overrides

--run trains `python launch.py OVERRIDES` (threads=1, into a temporary directory) through rdr.run.lifecycle.run and
times, inside that process, the per-actor evaluations (ActorScorer.columns), the rule's evaluations
(rdr.loop.train.evaluate) and the whole run, in wall and process CPU time: the share is measured under the same
load as the rest of the run, which two runs one after the other on a shared machine are not.

For each actor count N: an untrained agent, whose episodes all run to the horizon (the costliest evaluation, as
early in a run); one rule evaluation (rdr.loop.train.evaluate) and one per-actor evaluation
(rdr.recording.actor_eval.evaluate_actors) of --episodes episodes each, interleaved over --rounds (A B A B ...); and the
training of one evaluation interval, eval_every env steps each with one agent update, estimated from --updates
timed updates on a buffer of random transitions (methods that update at every env step: CMAES and CEPG train
at generation ends, so for them only the evaluation columns mean something). Reported: seconds of each
evaluation (median of the rounds), the per-actor evaluation over the rule's, and over the interval (training +
the rule's evaluation). Wall clock: on a shared machine the ratios, measured side by side, are what to read.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from benchmarks.common import compose
from rdr.algos import agent_class
from rdr.envs import make_env
from rdr.loop import train
from rdr.loop.train import evaluate
from rdr.recording.actor_eval import ActorScorer, evaluate_actors
from rdr.run import lifecycle
from rdr.setup.build import env_spec
from rdr.storage.buffer import ReplayBuffer


def seconds(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def measure(args: argparse.Namespace, n: int) -> str:
    """One table row for N = n actors."""
    def env():
        return make_env(args.env, 100, max_episode_steps=args.horizon)

    spec = env_spec(env())
    torch.manual_seed(0)
    cls = agent_class(args.algo)
    agent = cls(spec, cls.config_class(name=args.algo), n, 0.0, torch.device("cpu"), seed=0)
    rule_env, actor_envs = env(), [env() for _ in range(n)]
    rule, alone = [], []
    for _ in range(args.rounds):
        rule.append(seconds(lambda: evaluate(agent, rule_env, args.episodes, 100)))
        alone.append(seconds(lambda: evaluate_actors(agent, actor_envs, args.episodes, 100)))
    buffer = ReplayBuffer(spec.obs_dim, spec.act_dim, 10_000, torch.device("cpu"))
    rng = np.random.default_rng(0)
    for _ in range(buffer.capacity):
        obs, act = rng.standard_normal(spec.obs_dim), rng.uniform(-1, 1, spec.act_dim) * spec.max_action
        buffer.add(obs, act, float(rng.standard_normal()), rng.standard_normal(spec.obs_dim), False)
    agent.update(buffer)  # warm-up
    update = seconds(lambda: [agent.update(buffer) for _ in range(args.updates)]) / args.updates
    obs, _ = rule_env.reset(seed=0)
    step = seconds(lambda: [rule_env.step(agent.act(obs, explore=True)) for _ in range(200)]) / 200
    interval = args.eval_every * (update + step)
    r, a = statistics.median(rule), statistics.median(alone)
    return f"| {n} | {r:.2f} | {a:.2f} | {a / r:.2f} | {interval:.1f} | {a / (interval + r):.3f} |"


def timed_run(overrides: list[str]) -> None:
    """The share of one run's time spent in per-actor and in rule evaluations (wall and CPU seconds)."""
    spent = {"per-actor evaluation": [0.0, 0.0], "rule's evaluation": [0.0, 0.0]}

    def timing(name: str, fn):
        def wrapper(*args, **kwargs):
            wall, cpu = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name][0] += time.perf_counter() - wall
                spent[name][1] += time.process_time() - cpu
        return wrapper

    ActorScorer.columns = timing("per-actor evaluation", ActorScorer.columns)
    train.evaluate = timing("rule's evaluation", train.evaluate)
    with tempfile.TemporaryDirectory() as root:
        wall, cpu = time.perf_counter(), time.process_time()
        final = lifecycle.run(compose(*overrides, "threads=1", "progress=false", f"run_root={root}"))
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    print(f"launch.py {' '.join(overrides)}: final return {final:.6f}; whole run {wall:.1f} s wall, {cpu:.1f} s CPU")
    for name, (w, c) in spent.items():
        print(f"  {name}: {w:.1f} s wall ({100 * w / wall:.1f}%), {c:.1f} s CPU ({100 * c / cpu:.1f}%)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", nargs="*", metavar="OVERRIDE", help="time one run of launch.py OVERRIDES instead")
    parser.add_argument("--algo", default="darc")
    parser.add_argument("--actors", type=int, nargs="+", default=[2, 5, 10, 25])
    parser.add_argument("--env", default="RDR/Nav2D-v1", help="a gymnasium id")
    parser.add_argument("--horizon", type=int, default=1000)
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes (budget.eval_episodes)")
    parser.add_argument("--eval-every", type=int, default=1000, help="env steps between evaluations")
    parser.add_argument("--updates", type=int, default=20, help="agent updates timed to estimate one interval")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.run is not None:
        timed_run(args.run)
        return
    torch.set_num_threads(args.threads)
    print(f"{args.algo} on {args.env}, {args.episodes} episodes of {args.horizon} steps per evaluation, "
          f"{args.eval_every} training steps per interval, {args.threads} thread(s)")
    print("| N | rule evaluation (s) | per-actor evaluation (s) | per-actor / rule | training interval (s) | "
          "per-actor / (interval + rule) |")
    print("|---|---|---|---|---|---|")
    for n in args.actors:
        print(measure(args, n))


if __name__ == "__main__":
    main()

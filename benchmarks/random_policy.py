"""The return of a uniformly random policy, the floor every learning check must beat.

    python benchmarks/random_policy.py RDR/Nav2D-v1 --episodes 10 --seed 100

(seed 100 is the evaluation env's seed of a run with seed=0.)
"""

from __future__ import annotations

import argparse

import numpy as np

from rdr.envs import make_env


def random_returns(env_id: str, episodes: int, seed: int) -> list[float]:
    env = make_env(env_id, seed=seed)
    returns = []
    for _ in range(episodes):
        env.reset()
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("env_id")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=100)
    args = parser.parse_args()
    returns = random_returns(args.env_id, args.episodes, args.seed)
    print(f"{args.env_id}: uniform random policy, {args.episodes} episodes: mean {np.mean(returns):.1f}, "
          f"std {np.std(returns):.1f}, min {min(returns):.1f}, max {max(returns):.1f}")


if __name__ == "__main__":
    main()

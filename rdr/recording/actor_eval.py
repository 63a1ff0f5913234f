"""Every actor of a multi-actor method scored on its own at an evaluation, beside the method's rule.

Actor i acts alone and deterministically on an env instance of its own through the rule's first episodes:
the env is reset with the evaluation seed, then plainly between episodes, as `rdr.loop.train.evaluate` does, so
actor i meets the rule's start states (and, with random tasks, its tasks). The N actors advance in lockstep,
one batched forward pass per step. The rule's evaluation env, the training env and every RNG stay untouched,
so eval.csv's other columns and the final return are what they are without it (tested).

Beside the returns, each actor's value under the critic that judges it (`Diagnostics.actor_values`) on the run's
fixed diversity batch: the analysis picks "the best actor by its critic" from these, never from a test
return (docs/fidelity.md, "Evaluation: the rule, and every actor on its own").
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from rdr.algos import Diagnostics
from rdr.storage.run_record import in_final_window


def actor_actions(actors: Diagnostics, obs: np.ndarray) -> np.ndarray:
    """Actor i's deterministic action at its own observation obs[i]: [N, O] -> [N, A], one batched pass."""
    obs_t = torch.as_tensor(obs, dtype=torch.float32, device=actors.device).unsqueeze(1)  # [N, 1, O]
    with torch.no_grad():
        actions, _ = actors.actor_outputs(obs_t)
    return actions[:, 0].cpu().numpy()


def evaluate_actors(actors: Diagnostics, envs: list[gym.Env], episodes: int, seed: int) -> np.ndarray:
    """Returns [N, episodes]: actor i alone on envs[i], the episodes of `rdr.loop.train.evaluate` with this seed."""
    n = len(envs)
    returns = np.zeros((n, episodes))
    obs = np.stack([env.reset(seed=seed)[0] for env in envs])
    episode = np.zeros(n, dtype=np.int64)
    while (episode < episodes).any():
        actions = actor_actions(actors, obs)
        for i in np.flatnonzero(episode < episodes):
            obs[i], reward, terminated, truncated, _ = envs[i].step(actions[i])
            returns[i, episode[i]] += float(reward)
            if terminated or truncated:
                episode[i] += 1
                if episode[i] < episodes:
                    obs[i], _ = envs[i].reset()
    return returns


class ActorScorer:
    """The per-actor columns of eval.csv for one run: `actor_episodes`, and per actor i `actor{i}_return_mean`,
    `actor{i}_return_{e}` (episode e) and `actor{i}_q` (its critic's mean value on the diversity batch).

    They are filled at every evaluation in the final window (so the final return can be re-scored) and at those
    whose step is a multiple of `every` (None: all); elsewhere they are NaN, with actor_episodes 0. Every row
    carries every column: the CSV's header is fixed by its first row."""

    def __init__(self, make_env: Callable[[], gym.Env], n_actors: int, episodes: int, every: int | None,
                 seed: int, total_steps: int, final_window: int) -> None:
        self.make_env, self.n_actors, self.episodes, self.every = make_env, n_actors, episodes, every
        self.seed, self.total_steps, self.final_window = seed, total_steps, final_window
        self.envs: list[gym.Env] | None = None  # built at the first scored evaluation, then reset each time

    def due(self, step: int) -> bool:
        return self.every is None or step % self.every == 0 or in_final_window(step, self.total_steps,
                                                                                 self.final_window)

    def columns(self, actors: Diagnostics, step: int, states: Tensor) -> dict[str, float]:
        n, e, due = self.n_actors, self.episodes, self.due(step)
        if due:
            if self.envs is None:
                self.envs = [self.make_env() for _ in range(n)]
            returns = evaluate_actors(actors, self.envs, e, self.seed)
            with torch.no_grad():
                values = actors.actor_values(states).mean(dim=-1).cpu().numpy()
        else:
            returns, values = np.full((n, e), np.nan), np.full(n, np.nan)
        row = {"actor_episodes": float(e if due else 0)}
        for i in range(n):
            row[f"actor{i}_return_mean"] = float(returns[i].mean())
            row.update({f"actor{i}_return_{k}": float(r) for k, r in enumerate(returns[i])})
            row[f"actor{i}_q"] = float(values[i])
        return row

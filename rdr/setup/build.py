"""A run's parts, built from its config the same way wherever they are needed (the training loop, a finished
run loaded back by rdr.setup.loading, the renderer): its task's envs, the spec its agent is built for, and the agent;
`run_parts` builds everything the loop trains, and hands it to rdr.loop.train.Trainer."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from rdr.algos import Agent, EnvSpec, agent_class
from rdr.config.schema import Config
from rdr.envs import make_env
from rdr.recording.actor_eval import ActorScorer
from rdr.setup.validation import ConfigError
from rdr.storage.buffer import ReplayBuffer


def make_run_env(cfg: Config, seed: int, **extra: Any) -> gym.Env:
    """The run's task seeded with `seed`; `extra` adds constructor options (render_mode). A per_seed task is
    the one of the run's seed in every env of the run (training, evaluation, recording)."""
    env_cfg = cfg.env
    kwargs = {**env_cfg.kwargs, **extra}
    if env_cfg.task_mode == "per_seed":
        kwargs.setdefault("task_seed", cfg.seed)
    return make_env(env_cfg.id, seed, env_cfg.max_episode_steps, env_cfg.task_mode, **kwargs)


def env_spec(env: gym.Env) -> EnvSpec:
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or not np.allclose(space.low, -space.high):
        raise ConfigError(f"{env.spec.id}: the actors need a symmetric Box action space, got {space}")
    return EnvSpec(env.observation_space.shape[0], space.shape[0], space.high.astype(np.float32))


def make_agent(cfg: Config, spec: EnvSpec, n_actors: int, device: torch.device) -> Agent:
    """The run's agent, freshly initialised (from the torch RNG state of the moment)."""
    return agent_class(cfg.algo.name)(spec, cfg.algo, n_actors, cfg.beta, device, cfg.seed)


@dataclass
class RunParts:
    """What the training loop trains: built from the config by `run_parts`, or small fakes in a test."""

    env: gym.Env
    eval_env: gym.Env  # the evaluation rule's
    make_eval_env: Callable[[], gym.Env]  # more envs like eval_env, fresh: the trajectories', each actor's own
    agent: Agent
    buffer: ReplayBuffer
    actor_scorer: ActorScorer | None = None  # each actor scored alone at evaluations (rdr/recording/actor_eval.py)


def run_parts(cfg: Config, n_actors: int, device: torch.device) -> RunParts:
    """The run's parts as it starts from step 0. The agent's networks are drawn from the torch RNG state of the
    moment, after both envs are made, as they always were."""
    env = make_run_env(cfg, cfg.seed)
    make_eval_env = functools.partial(make_run_env, cfg, cfg.seed + 100)
    eval_env = make_eval_env()
    spec = env_spec(env)
    agent = make_agent(cfg, spec, n_actors, device)
    if cfg.compile:
        agent.compile()
    buffer = ReplayBuffer(spec.obs_dim, spec.act_dim, min(cfg.algo.buffer_size, cfg.budget.total_steps), device)
    return RunParts(env, eval_env, make_eval_env, agent, buffer, actor_scorer(cfg, n_actors, make_eval_env))


def actor_scorer(cfg: Config, n_actors: int, make_eval_env: Callable[[], gym.Env]) -> ActorScorer | None:
    """Each actor scored alone at evaluations; None for one actor, or when turned off (actor_eval_episodes=0)."""
    b = cfg.budget
    episodes = b.eval_episodes if cfg.actor_eval_episodes is None else cfg.actor_eval_episodes
    if n_actors < 2 or episodes == 0:
        return None
    return ActorScorer(make_eval_env, n_actors, episodes, cfg.actor_eval_every, cfg.seed + 100, b.total_steps,
                       b.final_window)

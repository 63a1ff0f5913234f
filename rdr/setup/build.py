"""A run's parts, built from its config the same way wherever they are needed (the training loop, a finished
run loaded back by rdr.setup.loading, the renderer): its task's envs, the spec its agent is built for, and the agent."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from rdr.algos import Agent, EnvSpec, agent_class
from rdr.config.schema import Config
from rdr.envs import make_env
from rdr.setup.validation import ConfigError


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

"""Independent reference computations for the tests: one member of an ensemble as a plain MLP."""

from __future__ import annotations

from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

import rdr.config
from rdr.nets import EnsembleMLP

CONF = Path(__file__).resolve().parents[1] / "conf"
rdr.config.register()

# A run small enough for unit tests of the loop: 300 steps, short episodes, small networks.
TINY = ["budget=smoke", "budget.total_steps=300", "budget.start_steps=100", "budget.eval_every=100",
        "budget.final_window=100", "budget.eval_episodes=1", "budget.checkpoint_every=100", "budget.log_every=20",
        "env.max_episode_steps=50", "algo.hidden=[32,32]", "algo.batch_size=32", "progress=false", "threads=1"]


def compose_config(*overrides: str):
    """The config `python launch.py OVERRIDES...` would run."""
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def member_forward(net: EnsembleMLP, m: int, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Member m of `net` on x [B, in], evaluated layer by layer with plain matmuls."""
    h = x
    for layer in net.hidden:
        h = torch.relu(h @ layer.weight[m] + layer.bias[m, 0])
    return h @ net.head.weight[m] + net.head.bias[m, 0], h


def q_value(critics, m: int, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    return member_forward(critics.net, m, torch.cat([obs, act], dim=-1))[0].squeeze(-1)


def actor_action(actors, i: int, obs: torch.Tensor) -> torch.Tensor:
    return actors.max_action * torch.tanh(member_forward(actors.net, i, obs)[0])

"""Independent reference computations for the tests: one member of an ensemble as a plain MLP."""

from __future__ import annotations

import dataclasses
import functools
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import rdr.hydra_config
from rdr.config import AlgoConfig, Config
from rdr.nets import EnsembleMLP
from rdr.validation import ConfigError, validate

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
rdr.hydra_config.register()

# A run small enough for unit tests of the loop: 300 steps, short episodes, small networks; on the CPU, so the
# tests' exact values and files are the same on a GPU machine (the CUDA path: test_devices, gpu_smoke.py).
TINY = ["device=cpu", "budget=smoke", "budget.total_steps=300", "budget.start_steps=100", "budget.eval_every=100",
        "budget.final_window=100", "budget.eval_episodes=1", "budget.checkpoint_every=100", "budget.log_every=20",
        "env.max_episode_steps=50", "algo.hidden=[32,32]", "algo.batch_size=32", "progress=false", "threads=1"]


# A run through launch.py that takes seconds: the smoke budget (300 steps) with 8-unit networks, on the CPU.
SMOKE = ["device=cpu", "budget=smoke", "algo.hidden=[8]", "algo.batch_size=8", "threads=1"]


def launch_run(tmp_path: Path, *overrides: str, timeout: int = 600) -> dict:
    """`python launch.py OVERRIDES` into tmp_path, which must end up holding exactly one run: its result.json."""
    cmd = [sys.executable, "launch.py", *overrides, f"run_root={tmp_path}", "progress=false"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    (result,) = tmp_path.rglob("result.json")
    return json.loads(result.read_text())


def train_columns(tmp_path: Path) -> set[str]:
    """The columns of the one train.csv below tmp_path."""
    (train,) = tmp_path.rglob("train.csv")
    return set(train.read_text().splitlines()[0].split(","))


def assert_states_equal(a, b) -> None:
    """Two state dicts (nested dicts, lists, tensors, plain values) hold exactly the same values."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            assert_states_equal(a[key], b[key])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert_states_equal(x, y)
    elif torch.is_tensor(a):
        assert torch.equal(a, b)
    else:
        assert a == b


def compose_config(*overrides: str):
    """The config `python launch.py OVERRIDES...` would run."""
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides))


@functools.cache
def smoke_run() -> Config:
    """The config of a smoke run at beta 0 (composed once; copy it before changing it)."""
    return OmegaConf.to_object(compose_config(*SMOKE, "beta=0"))


def refused(algo: AlgoConfig, n_actors: int | None = None, beta: float = 0.0, **run) -> str:
    """Why validation refuses a smoke run of the algorithm config `algo` (it must refuse it): its message."""
    cfg = dataclasses.replace(smoke_run(), algo=algo, n_actors=n_actors, beta=beta, **run)
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    return str(err.value)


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

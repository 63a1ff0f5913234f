"""What the tests share, defined once: composed configs and runs, small agents and the data they train on, and
independent reference computations (one member of an ensemble as a plain MLP). tests/synthetic_runs.py holds
the analysis tests' synthetic run directories."""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import rdr.commands.hydra_config
from rdr.algos import Agent, EnvSpec, agent_class
from rdr.config.schema import AlgoConfig, Config
from rdr.learning.nets import EnsembleMLP
from rdr.setup.validation import ConfigError, validate
from rdr.storage.buffer import Batch, ReplayBuffer

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as tomli (the test extra installs it there)
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
rdr.commands.hydra_config.register()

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


# ----- small agents and their data --------------------------------------------------------------------------
CPU = torch.device("cpu")
B = 4  # the unit tests' minibatch size
SPEC = EnvSpec(obs_dim=3, act_dim=2, max_action=np.array([1.0, 0.5], dtype=np.float32))  # bounds per dimension
NAV_SPEC = EnvSpec(obs_dim=2, act_dim=2, max_action=np.full(2, 0.1, dtype=np.float32))  # 2DNav's shapes


def make(name: str, n_actors: int = 2, beta: float = 0.0, seed: int = 0, spec: EnvSpec = SPEC,
         **overrides) -> Agent:
    """Algorithm `name` for `spec` with 8-unit networks and minibatches of B (`overrides`: other config values),
    its networks drawn after torch.manual_seed(seed)."""
    cls = agent_class(name)
    cfg = cls.config_class(name=name, **{"hidden": [8], "batch_size": B, **overrides})
    torch.manual_seed(seed)
    return cls(spec, cfg, n_actors, beta, CPU, seed)


def random_batch(k: int, b: int = B, seed: int = 1, spec: EnvSpec = SPEC, terminal: int = 0) -> Batch:
    """k minibatches of b random transitions for `spec`, actions uniform within its bounds and transition
    `terminal` of each minibatch terminal, drawn from a generator seeded `seed`."""
    g = torch.Generator().manual_seed(seed)
    not_done = torch.ones(k, b)
    not_done[:, terminal] = 0.0
    bound = torch.as_tensor(spec.max_action)
    return Batch(obs=torch.randn(k, b, spec.obs_dim, generator=g),
                 act=(torch.rand(k, b, spec.act_dim, generator=g) * 2 - 1) * bound,
                 rew=torch.randn(k, b, generator=g), next_obs=torch.randn(k, b, spec.obs_dim, generator=g),
                 not_done=not_done)


def filled_buffer(n: int = 64, seed: int = 2, spec: EnvSpec = SPEC,
                  capacity: int | None = None) -> ReplayBuffer:
    """A buffer of `capacity` slots (n by default) holding n random transitions for `spec`: actions uniform within
    its bounds, about one in ten terminal."""
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer(spec.obs_dim, spec.act_dim, capacity or n, CPU)
    for _ in range(n):
        buffer.add(rng.normal(size=spec.obs_dim), rng.uniform(-1, 1, spec.act_dim) * spec.max_action, rng.normal(),
                   rng.normal(size=spec.obs_dim), bool(rng.random() < 0.1))
    return buffer


def jitter(*modules) -> None:
    """Move target nets away from their online copies, so that using the wrong one shows."""
    with torch.no_grad():
        for module in modules:
            for p in module.parameters():
                p.add_(0.2 * torch.randn_like(p))


def roundtrip(state: dict) -> dict:
    """torch.save then torch.load(weights_only=True), the checkpoint path of the loop."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


def drive(agent, env, buffer: ReplayBuffer, steps: int, start_steps: int = 0) -> list[np.ndarray]:
    """The loop's call order (rdr/loop/train.py): act, step, store, update past start_steps, episode end.
    Starts from a reset; returns the actions taken."""
    obs, _ = env.reset()
    actions, ret = [], 0.0
    for _ in range(steps):
        action = env.action_space.sample() if buffer.size < start_steps else agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, reward, next_obs, terminated)
        actions.append(np.asarray(action))
        ret += float(reward)
        if buffer.size > start_steps:
            agent.update(buffer)
        if terminated or truncated:
            agent.on_episode_end(ret)
            obs, ret = env.reset()[0], 0.0
        else:
            obs = next_obs
    return actions


def explode(*args, **kwargs):
    """Stands in for the regulariser where a test asserts that it is never called."""
    raise AssertionError("the regulariser was called")


# ----- reference computations ---------------------------------------------------------------------------------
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

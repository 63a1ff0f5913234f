"""Shared pieces of the benchmarks: timing, statistics, FLOP counts, and the two training loops measured.

Every figure is taken as repeated chunks, interleaved between the systems compared (A B A B ...), so that a
load change on a shared machine hits both sides alike. Each chunk records wall time and the process's CPU
time (user + system, all threads): on an oversubscribed machine the wall rate mostly measures the share of
the cores the scheduler gave us, while work per CPU-second (one thread) still measures the code.
"""

from __future__ import annotations

import os
import resource
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # `python benchmarks/x.py` as well as `python -m benchmarks.x`
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import torch  # noqa: E402

CONF = REPO / "conf"
HUGE = 10**9  # eval_every / checkpoint_every that never fire inside a measurement


# ----- timing and statistics ------------------------------------------------------------------------------
@dataclass
class Chunk:
    units: int  # env steps or updates done in the chunk
    wall: float
    user: float
    sys: float

    @property
    def rate(self) -> float:
        return self.units / self.wall

    @property
    def cpu_rate(self) -> float:
        return self.units / max(self.user + self.sys, 1e-9)

    @property
    def sys_share(self) -> float:
        return self.sys / max(self.user + self.sys, 1e-9)


def timed(fn: Callable[[int], object], units: int) -> Chunk:
    """Run fn(units); wall time and this process's user and system CPU time (all threads, microseconds)."""
    r0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    fn(units)
    w1, r1 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
    return Chunk(units, w1 - w0, r1.ru_utime - r0.ru_utime, r1.ru_stime - r0.ru_stime)


def stats(values: Sequence[float]) -> dict[str, float]:
    return {"min": min(values), "median": statistics.median(values), "max": max(values), "n": len(values)}


def fmt(s: dict[str, float], digits: int = 1) -> str:
    return f"{s['median']:.{digits}f} [{s['min']:.{digits}f}, {s['max']:.{digits}f}]"


def load() -> tuple[float, float, float]:
    return tuple(round(x, 2) for x in os.getloadavg())


@dataclass
class Series:
    """Chunks of one system, one per round."""

    name: str
    chunks: list[Chunk] = field(default_factory=list)

    def rates(self, cpu: bool = False) -> list[float]:
        return [c.cpu_rate if cpu else c.rate for c in self.chunks]

    def summary(self) -> dict:
        return {"rate": stats(self.rates()), "cpu_rate": stats(self.rates(cpu=True)),
                "sys_share": stats([c.sys_share for c in self.chunks]),
                "chunks": [vars(c) for c in self.chunks]}


def ratios(a: Series, b: Series, cpu: bool = False) -> dict[str, float]:
    """Per-round ratio a/b (the two chunks of one round ran next to each other)."""
    return stats([x / y for x, y in zip(a.rates(cpu), b.rates(cpu))])


def interleave(cases: dict[str, tuple[Callable[[int], object], int]], rounds: int,
               on_round: Callable[[int], None] | None = None) -> dict[str, Series]:
    """ABAB: each round runs every case once, in the same order; returns one Series per case."""
    series = {name: Series(name) for name in cases}
    for r in range(rounds):
        for name, (fn, units) in cases.items():
            series[name].chunks.append(timed(fn, units))
        if on_round is not None:
            on_round(r)
    return series


def flops_of(fn: Callable[[], object]) -> int:
    """Matmul FLOPs (forward and backward) that fn executes, counted by torch's FlopCounterMode."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def capture_gemms(fn: Callable[[], object]) -> list[tuple]:
    """Every matmul kernel call (forward and backward) fn makes, as (op, argument specs), in order."""
    from torch.utils._python_dispatch import TorchDispatchMode

    aten = torch.ops.aten
    gemms = {aten.mm.default, aten.bmm.default, aten.baddbmm.default, aten.addmm.default}
    calls: list[tuple] = []

    def spec(a):
        return ("tensor", tuple(a.shape), tuple(a.stride())) if isinstance(a, torch.Tensor) else ("value", a)

    class Capture(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            if func in gemms:
                calls.append((func, [spec(a) for a in args], {k: spec(v) for k, v in kwargs.items()}))
            return func(*args, **kwargs)

    with Capture():
        fn()
    return calls


def gemm_replay(calls: list[tuple], repeats: int = 5, per_chunk: int = 3) -> dict:
    """The same matmuls (shapes, strides, transposes) as plain kernel calls on random data: the time an update
    would take if it did nothing but its matmuls. Best of `repeats` chunks of `per_chunk` replays."""
    gen = torch.Generator().manual_seed(0)

    def make(s):
        if s[0] == "value":
            return s[1]
        shape, stride = s[1], s[2]
        size = 1 + sum((n - 1) * st for n, st in zip(shape, stride)) if all(shape) else 0
        return torch.randn(max(size, 1), generator=gen).as_strided(shape, stride)

    prepared = [(op, [make(a) for a in args], {k: make(v) for k, v in kw.items()}) for op, args, kw in calls]

    def replay(k: int) -> None:
        for _ in range(k):
            for op, args, kw in prepared:
                op(*args, **kw)

    replay(1)
    chunks = [timed(replay, per_chunk) for _ in range(repeats)]
    return {"seconds_wall": min(c.wall for c in chunks) / per_chunk,
            "seconds_cpu": min(c.user + c.sys for c in chunks) / per_chunk, "calls": len(calls)}


def machine() -> dict:
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
            "torch": torch.__version__, "numpy": np.__version__, "python": sys.version.split()[0],
            "torch_threads": torch.get_num_threads(),
            "env": {k: os.environ[k] for k in sorted(os.environ) if k.startswith(("MALLOC_", "OMP_", "MKL_", "GOMP_"))}}


# ----- the project's loop, through its real code path ------------------------------------------------------
def compose(*overrides: str):
    """The Config `python launch.py OVERRIDES...` would run (an OmegaConf-free dataclass tree)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    import rdr.commands.hydra_config

    rdr.commands.hydra_config.register()
    GlobalHydra.instance().clear()
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = hydra_compose("config", overrides=list(overrides))
    return OmegaConf.to_object(cfg)


class ProjectLoop:
    """rdr.loop.train.Trainer on a composed config, advanced in chunks of env steps (no evaluation, no checkpoint).

    Each `advance(k)` raises budget.total_steps by k and calls Trainer.train(), the loop every run uses:
    act, env step, buffer add, agent.update after start_steps, the every-log_every-updates train.csv row."""

    def __init__(self, overrides: Sequence[str], total_steps: int, start_steps: int, root: Path,
                 lever: Callable[[object], None] | None = None) -> None:
        from rdr.config.identity import identity_of
        from rdr.config.schema import actor_count
        from rdr.loop.train import Trainer
        from rdr.run.lifecycle import seed_everything
        from rdr.setup.build import run_parts
        from rdr.storage.records import RunDirectory

        cfg = compose(*overrides, "budget=smoke", f"budget.total_steps={total_steps}",
                      f"budget.start_steps={start_steps}", f"budget.eval_every={HUGE}",
                      f"budget.checkpoint_every={HUGE}", f"budget.final_window={total_steps}",
                      "budget.log_every=1000", "progress=false")
        self.cfg = cfg
        seed_everything(cfg.seed)
        path = Path(tempfile.mkdtemp(prefix="run-", dir=root))
        n_actors = actor_count(cfg.n_actors, cfg.algo.default_actors)
        parts = run_parts(cfg, n_actors, torch.device("cpu"))
        self.trainer = Trainer(cfg, parts, RunDirectory(path), identity_of(cfg, n_actors, "cpu"))
        if lever is not None:
            lever(self.trainer.agent)

    @property
    def step(self) -> int:
        return self.trainer.progress.step

    @property
    def agent(self):
        return self.trainer.agent

    def advance(self, steps: int) -> None:
        self.trainer.budget.total_steps = self.trainer.progress.step + steps
        self.trainer.train()


class SB3Loop:
    """Stable-Baselines3's TD3 with the project's TD3 hyperparameters, advanced with learn() in chunks."""

    def __init__(self, env_id: str, total_steps: int, start_steps: int, seed: int = 0) -> None:
        import gymnasium as gym
        from stable_baselines3 import TD3
        from stable_baselines3.common.noise import NormalActionNoise

        env = gym.make(env_id)
        act_dim = env.action_space.shape[0]
        bound = float(env.action_space.high[0])
        self.model = TD3("MlpPolicy", env, learning_rate=1e-3, buffer_size=total_steps, learning_starts=start_steps,
                         batch_size=256, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, policy_delay=2,
                         target_policy_noise=0.2, target_noise_clip=0.5,
                         action_noise=NormalActionNoise(np.zeros(act_dim), 0.1 * bound * np.ones(act_dim)),
                         policy_kwargs={"net_arch": [256, 256]}, device="cpu", verbose=0, seed=seed)
        self.started = False

    @property
    def step(self) -> int:
        return self.model.num_timesteps

    def advance(self, steps: int) -> None:
        self.model.learn(steps, reset_num_timesteps=not self.started, progress_bar=False)
        self.started = True

    def update(self, n: int) -> None:
        self.model.train(gradient_steps=n, batch_size=256)


def random_buffer(obs_dim: int, act_dim: int, size: int):
    """A full ReplayBuffer of random transitions (update-only measurements)."""
    from rdr.storage.buffer import ReplayBuffer

    buf = ReplayBuffer(obs_dim, act_dim, size, torch.device("cpu"))
    gen = torch.Generator().manual_seed(0)
    for value in buf.data.values():
        value.copy_(torch.randn(value.shape, generator=gen))
    buf.data["not_done"].fill_(1.0)
    buf.size = size
    return buf

"""The one shared training loop: collect, store, update, evaluate, log, checkpoint.

It knows no algorithm: it calls `agent.act`, `agent.update` after each env step past the random start
steps, `agent.on_episode_end`, and `agent.eval_act` for evaluation. It knows no run directory's history
either: deciding whether to train, resume or skip, and recording how the run ended, is the lifecycle's
(rdr/run/lifecycle.py), which has rdr.setup.build make the run's parts, hands them to a Trainer and calls `train`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from rdr.algos import Agent
from rdr.config.schema import Config
from rdr.envs.state import env_state, restore_env_state
from rdr.loop.progress_bar import run_progress
from rdr.recording.trajectory_log import record_trajectories, save_trajectories, supported, trajectory_file
from rdr.setup import devices
from rdr.setup.build import RunParts
from rdr.storage import checkpoint
from rdr.storage.records import RunDirectory
from rdr.storage.run_record import Status, final_return

devices.set_cublas_workspace()  # entry points other than rdr.commands.launch (which sets it before torch loads)

DIVERSITY_BATCH = 256

# Receives every row the loop logs, after it is in the CSV: ("train" | "eval", row). Tracking backends and
# the tuner's pruner are sinks; the CSV files stay the source of truth that resume trims and analysis reads.
RowSink = Callable[[str, dict[str, float]], None]


class Diverged(RuntimeError):
    """A loss or parameter became NaN or infinite."""

    status = Status.DIVERGED  # what the trackers close the run with, as result.json records it


class CheckpointError(RuntimeError):
    """The checkpoint could not be written."""


def evaluate(agent: Agent, env: gym.Env, episodes: int, seed: int) -> list[float]:
    """Deterministic episodes on the evaluation env; their steps never count toward the budget.

    The env is reseeded with `seed` first, so every evaluation sees the same start states (and, with
    random tasks, the same tasks), as sfujim/TD3 and DARC's eval_policy do with `eval_env.seed(seed + 100)`."""
    returns = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed if episode == 0 else None)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(agent.eval_act(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns


@dataclass
class Progress:
    """The loop's counters: everything besides the agent, buffer and RNGs needed to resume."""

    step: int = 0
    episode: int = 0
    episode_return: float = 0.0
    episode_steps: int = 0


class Trainer:
    """The loop over what it is handed (`parts`: rdr.setup.build.run_parts, or fakes in a test); the config gives its
    budget, seeds and recording settings, `identity` the experiment its checkpoints belong to."""

    def __init__(self, cfg: Config, parts: RunParts, run_dir: RunDirectory, identity: dict,
                 sinks: Sequence[RowSink] = ()) -> None:
        self.cfg, self.budget, self.run_dir = cfg, cfg.budget, run_dir
        self.sinks = list(sinks)
        self.on_checkpoint: list[Callable[[int], None]] = []  # told the step of every committed checkpoint
        self.env, self.eval_env, self.make_eval_env = parts.env, parts.eval_env, parts.make_eval_env
        self.agent, self.buffer, self.actor_scorer = parts.agent, parts.buffer, parts.actor_scorer
        self.device = self.agent.device
        self.identity = identity  # the run's (rdr.config.identity.identity_of), which its checkpoints carry
        self.progress = Progress()
        self.eval_rows: list[tuple[int, float]] = []
        self.diversity_states: torch.Tensor | None = None
        self.obs, _ = self.env.reset(seed=cfg.seed)
        self.last_eval = math.nan
        self.started_at: float | None = None  # perf_counter() when train() began

    # ----- checkpointing ----------------------------------------------------------------------------
    def state(self) -> dict:
        """Everything but the replay buffer, whose manifest the checkpoint's header holds."""
        p = self.progress
        return {"agent": self.agent.state_dict(),
                "rng": checkpoint.rng_states(self.device), "env": checkpoint.env_rng_state(self.env),
                "env_state": env_state(self.env), "eval_env": checkpoint.env_rng_state(self.eval_env),
                "progress": vars(p).copy(), "eval_rows": [list(r) for r in self.eval_rows],
                "diversity_states": self.diversity_states, "obs": torch.as_tensor(self.obs),
                "logs": {log.name: log.text.decode() for log in self.run_dir.logs}}

    def restore(self, state: dict, replay_manifest: dict) -> None:
        """Load a checkpoint that rdr.storage.checkpoint.verify passed (its copy of the logs is the lifecycle's to
        write)."""
        self.agent.load_state_dict(state["agent"])
        self.buffer.load(self.run_dir.replay_path, replay_manifest)
        checkpoint.restore_rng_states(state["rng"], self.device)
        checkpoint.restore_env_rng_state(self.env, state["env"])
        restore_env_state(self.env, state["env_state"])
        checkpoint.restore_env_rng_state(self.eval_env, state["eval_env"])
        self.progress = Progress(**state["progress"])
        self.eval_rows = [(int(s), float(r)) for s, r in state["eval_rows"]]
        self.diversity_states = state["diversity_states"]
        self.obs = state["obs"].numpy()
        if self.eval_rows:
            self.last_eval = self.eval_rows[-1][1]

    def save_checkpoint(self) -> None:
        """Write the whole state; the replay chunks first, then checkpoint.pt, which commits them and keeps the
        previous checkpoint as checkpoint.prev.pt (rdr.storage.checkpoint.write).

        Any failure (disk full, read-only directory) leaves the previous checkpoint intact, and no file of the
        failed save behind. A log changed under the run is put back first, so the checkpoint carries what it logged."""
        self.check_finite()
        try:
            self.run_dir.repair_logs()
            checkpoint.write(self.run_dir, self.buffer, self.state(), self.identity, self.progress.step)
        except OSError as err:
            raise CheckpointError(f"could not write the checkpoint at step {self.progress.step} in "
                                  f"{self.run_dir.path}: {err}; the previous checkpoint is intact") from err
        for listener in self.on_checkpoint:
            listener(self.progress.step)

    # ----- the loop ---------------------------------------------------------------------------------
    def train(self, after_step: Callable[[Trainer], None] | None = None) -> None:
        """Train to the budget; `after_step(self)` runs between two steps (the lifecycle's preemption check)."""
        b, p = self.budget, self.progress
        start_time, start_step = time.perf_counter(), p.step
        self.started_at = start_time  # an interrupted attempt's wall time is measured from here too
        bar = run_progress(b.total_steps, p.step, f"{self.cfg.algo.name} {self.cfg.env.name}", self.cfg.progress)
        while p.step < b.total_steps:
            if p.step < b.start_steps:
                action = self.env.action_space.sample()
            else:
                action = self.agent.act(self.obs, explore=True)
            next_obs, reward, terminated, truncated, _ = self.env.step(action)
            self.buffer.add(self.obs, action, reward, next_obs, terminated)
            p.step += 1
            p.episode_return += float(reward)
            p.episode_steps += 1
            if p.step > b.start_steps:
                logs = self.agent.update(self.buffer)
                if logs and self.agent_updates % b.log_every == 0:
                    self.log_train(logs)
            if terminated or truncated:
                self.agent.on_episode_end(p.episode_return)
                p.episode += 1
                p.episode_return, p.episode_steps = 0.0, 0
                self.obs, _ = self.env.reset()
            else:
                self.obs = next_obs
            if p.step % b.eval_every == 0:
                elapsed = time.perf_counter() - start_time
                self.log_eval(elapsed, (p.step - start_step) / max(elapsed, 1e-9))
                self.record_trajectories_if_due()
                bar.evaluated(p.step, self.last_eval)
            if p.step % 100 == 0 or p.step == b.total_steps:
                bar.advance(p.step)
            if p.step % b.checkpoint_every == 0 and p.step < b.total_steps:
                self.save_checkpoint()
            if after_step is not None:
                after_step(self)
        bar.close()
        self.wall_time = time.perf_counter() - start_time
        self.steps_per_second = (p.step - start_step) / max(self.wall_time, 1e-9)

    @property
    def agent_updates(self) -> int:
        return self.progress.step - self.budget.start_steps

    def log_train(self, logs: dict[str, torch.Tensor]) -> None:
        values = {k: float(v) for k, v in logs.items()}  # the loop's only host sync, every log_every updates
        bad = [k for k, v in values.items() if not math.isfinite(v)]
        if bad:
            raise Diverged(f"{bad[0]} became {values[bad[0]]} at step {self.progress.step}")
        self.emit("train", {"step": self.progress.step, "update": self.agent_updates, **values})

    def check_finite(self) -> None:
        """Parameters and optimiser states, before every checkpoint: a checkpoint is only written finite, so a
        resume can tell a damaged file from a diverged run."""
        bad = checkpoint.non_finite(self.agent.state_dict(), "agent")
        if bad:
            raise Diverged(f"{bad[0]} holds NaN or inf at step {self.progress.step}")

    def log_eval(self, elapsed: float, steps_per_second: float) -> None:
        returns = evaluate(self.agent, self.eval_env, self.budget.eval_episodes, self.cfg.seed + 100)
        step = self.progress.step
        self.last_eval = float(np.mean(returns))
        self.eval_rows.append((step, self.last_eval))
        row = {"step": step, "return_mean": self.last_eval, "return_std": float(np.std(returns))}
        row.update({f"return_{i}": r for i, r in enumerate(returns)})
        row.update(wall_time_s=elapsed, env_steps_per_s=steps_per_second)
        row.update(self.diversity())
        if self.actor_scorer is not None:
            row.update(self.actor_scorer.columns(self.agent.diagnostics, step,
                                                 self.diversity_states.to(self.agent.device)))
        self.emit("eval", row)

    def emit(self, kind: str, row: dict[str, float]) -> None:
        """Append the row to its CSV, then hand it to every sink; a sink that raises (the pruner's StopRun) does so
        after the others have the row too."""
        (self.run_dir.eval_log if kind == "eval" else self.run_dir.train_log).write(row)
        raised = None
        for sink in self.sinks:
            try:
                sink(kind, row)
            except Exception as err:
                raised = raised or err
        if raised is not None:
            raise raised

    def record_trajectories_if_due(self) -> None:
        """Each actor's and the evaluation policy's trajectory, on fresh envs with their own seeds, so
        recording touches no training or evaluation RNG: at the final evaluation, and every
        `trajectory_every` steps if set."""
        step, every = self.progress.step, self.cfg.trajectory_every
        final = step + self.budget.eval_every > self.budget.total_steps  # the last evaluation of the run
        if not supported(self.cfg.env.id) or (not final and not (every and step % every == 0)):
            return
        data = record_trajectories(self.agent, self.make_eval_env, self.cfg.trajectory_starts, self.cfg.seed + 100,
                                   step=step)
        save_trajectories(trajectory_file(self.run_dir.path, step), data)

    def diversity(self) -> dict[str, float]:
        """Diversity metrics on a fixed batch of replay states, drawn once with its own generator."""
        if self.diversity_states is None:
            gen = torch.Generator().manual_seed(self.cfg.seed + 1)
            idx = torch.randint(0, self.buffer.size, (DIVERSITY_BATCH,), generator=gen)
            self.diversity_states = self.buffer.data["obs"][idx.to(self.buffer.device)].cpu()
        return self.agent.diagnostics.diversity(self.diversity_states.to(self.agent.device))

    def final_return(self) -> float:
        return final_return(self.eval_rows, self.budget.total_steps, self.budget.final_window)


"""The one shared training loop: collect, store, update, evaluate, log, checkpoint.

It knows no algorithm: it calls `agent.act`, `agent.update` after each env step past the random start
steps, `agent.on_episode_end`, and `agent.eval_act` for evaluation. `run(cfg)` is the Hydra entry point:
it validates the config, claims the run directory, and trains, resumes from a verified checkpoint, or
skips a finished (or diverged) run.
"""

from __future__ import annotations

import logging
import math
import random
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from hydra.errors import CompactHydraException
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from rdr import checkpoint, devices, tracking
from rdr.actor_eval import ActorScorer
from rdr.algos import Agent, EnvSpec, agent_class
from rdr.buffer import ReplayBuffer
from rdr.config import Config, run_path, without_later_keys_at_old_values, without_runtime_keys
from rdr.envs import make_env
from rdr.envs.state import env_state, restore_env_state
from rdr.records import RunDirectory, RunDirectoryConflict, provenance
from rdr.trajectories import record_trajectories, save_trajectories, supported, trajectory_file
from rdr.validation import ConfigError, validate

log = logging.getLogger(__name__)
devices.set_cublas_workspace()  # entry points other than rdr.cli (which sets it before torch loads)

DIVERSITY_BATCH = 256

# Receives every row the loop logs, after it is in the CSV: ("train" | "eval", row). Tracking backends and
# the tuner's pruner are sinks; the CSV files stay the source of truth that resume trims and analysis reads.
RowSink = Callable[[str, dict[str, float]], None]


class Diverged(RuntimeError):
    """A loss or parameter became NaN or infinite."""


class CheckpointError(RuntimeError):
    """The checkpoint could not be written."""


class StopRun(Exception):
    """Raised by a sink to end the run early (the tuner's pruner); the run is recorded with `status`
    (e.g. "pruned"), not as failed."""

    def __init__(self, status: str, reason: str) -> None:
        super().__init__(reason)
        self.status = status


class Preempted(BaseException):
    """A preemption signal arrived; a checkpoint was saved at `step`."""

    def __init__(self, signum: int, step: int) -> None:
        super().__init__(f"{signal.Signals(signum).name} at step {step}; checkpoint saved")
        self.signum, self.step = signum, step


class PreemptionGuard:
    """Turns SIGTERM, SIGUSR1 and SIGUSR2 (SLURM's preemption and time-limit warnings; submitit uses USR2)
    into a flag the loop checks after each step, so the checkpoint is taken between two steps."""

    SIGNALS = (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2)

    def __init__(self) -> None:
        self.signal: int | None = None
        self.previous: dict[int, object] = {}

    def __enter__(self) -> PreemptionGuard:
        if threading.current_thread() is threading.main_thread():  # handlers can only be set there
            for signum in self.SIGNALS:
                self.previous[signum] = signal.signal(signum, self._note)
        return self

    def _note(self, signum: int, frame: object) -> None:
        self.signal = signum

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self.previous.items():
            signal.signal(signum, handler)

    def pass_on(self, signum: int) -> None:
        """After the checkpoint: hand the signal to whoever handled it before (submitit requeues the job),
        or end the process the way the signal would have."""
        handler = self.previous.get(signum)
        if callable(handler):
            handler(signum, None)
        raise SystemExit(128 + signum)


def env_spec(env: gym.Env) -> EnvSpec:
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or not np.allclose(space.low, -space.high):
        raise ConfigError(f"{env.spec.id}: the actors need a symmetric Box action space, got {space}")
    return EnvSpec(env.observation_space.shape[0], space.shape[0], space.high.astype(np.float32))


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


def final_return(eval_rows: list[tuple[int, float]], total_steps: int, final_window: int) -> float:
    """Mean evaluation return over the evaluations in the last `final_window` steps (paper: 100k of 1M)."""
    window = [ret for step, ret in eval_rows if step > total_steps - final_window]
    return float(np.mean(window)) if window else math.nan


@dataclass
class Progress:
    """The loop's counters: everything besides the agent, buffer and RNGs needed to resume."""

    step: int = 0
    episode: int = 0
    episode_return: float = 0.0
    episode_steps: int = 0


class Trainer:
    def __init__(self, cfg: Config, n_actors: int, device: torch.device, run_dir: RunDirectory,
                 sinks: Sequence[RowSink] = ()) -> None:
        self.cfg, self.budget, self.run_dir, self.device = cfg, cfg.budget, run_dir, device
        self.sinks = list(sinks)
        env_cfg = cfg.env
        kwargs = dict(env_cfg.kwargs)
        if env_cfg.task_mode == "per_seed":
            kwargs.setdefault("task_seed", cfg.seed)  # the evaluation env must get the training env's task
        self.env_kwargs = kwargs
        self.env = make_env(env_cfg.id, cfg.seed, env_cfg.max_episode_steps, env_cfg.task_mode, **kwargs)
        self.eval_env = self.make_eval_env()
        spec = env_spec(self.env)
        self.agent = agent_class(cfg.algo.name)(spec, cfg.algo, n_actors, cfg.beta, device, cfg.seed)
        self.actor_scorer = self.make_actor_scorer(n_actors)
        self.identity = identity_of(cfg, n_actors, device.type)
        if cfg.compile:
            self.agent.compile()
        capacity = min(cfg.algo.buffer_size, self.budget.total_steps)
        self.buffer = ReplayBuffer(spec.obs_dim, spec.act_dim, capacity, device)
        self.progress = Progress()
        self.eval_rows: list[tuple[int, float]] = []
        self.diversity_states: torch.Tensor | None = None
        self.obs, _ = self.env.reset(seed=cfg.seed)
        self.last_eval = math.nan

    def make_eval_env(self) -> gym.Env:
        """An env as the evaluation's: the task and settings of the run, seeded seed + 100."""
        env_cfg = self.cfg.env
        return make_env(env_cfg.id, self.cfg.seed + 100, env_cfg.max_episode_steps, env_cfg.task_mode,
                        **self.env_kwargs)

    def make_actor_scorer(self, n_actors: int) -> ActorScorer | None:
        """Each actor scored alone at evaluations (rdr/actor_eval.py); None for one actor, or when turned off."""
        cfg, b = self.cfg, self.budget
        episodes = b.eval_episodes if cfg.actor_eval_episodes is None else cfg.actor_eval_episodes
        if n_actors < 2 or episodes == 0:
            return None
        return ActorScorer(self.make_eval_env, n_actors, episodes, cfg.actor_eval_every, cfg.seed + 100,
                           final_after=b.total_steps - b.final_window)

    # ----- checkpointing ----------------------------------------------------------------------------
    def state(self) -> dict:
        """Everything but the replay buffer, whose manifest the checkpoint's header holds."""
        p = self.progress
        return {"agent": self.agent.state_dict(),
                "rng": checkpoint.rng_states(self.device), "env": checkpoint.env_rng_state(self.env),
                "env_state": env_state(self.env), "eval_env": checkpoint.env_rng_state(self.eval_env),
                "progress": vars(p).copy(), "eval_rows": [list(r) for r in self.eval_rows],
                "diversity_states": self.diversity_states, "obs": torch.as_tensor(self.obs)}

    def restore(self, state: dict, replay_manifest: dict) -> None:
        """Load a checkpoint that rdr.checkpoint.verify passed."""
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
        previous checkpoint as checkpoint.prev.pt (rdr.checkpoint.write).

        Any failure (disk full, read-only directory) leaves the previous checkpoint intact."""
        self.check_finite()
        try:
            checkpoint.write(self.run_dir, self.buffer, self.state(), self.identity, self.progress.step)
        except OSError as err:
            raise CheckpointError(f"could not write the checkpoint in {self.run_dir.path}: {err}; "
                                  f"the previous checkpoint is intact") from err

    # ----- the loop ---------------------------------------------------------------------------------
    def train(self, stop: PreemptionGuard | None = None) -> None:
        b, p = self.budget, self.progress
        start_time, start_step = time.perf_counter(), p.step
        bar = tqdm(total=b.total_steps, initial=p.step, disable=not self.cfg.progress, unit="step",
                   dynamic_ncols=True, mininterval=1.0, desc=f"{self.cfg.algo.name} {self.cfg.env.name}")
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
                bar.set_postfix(eval=f"{self.last_eval:.2f}", refresh=False)
            if p.step % 100 == 0 or p.step == b.total_steps:
                bar.update(p.step - bar.n)
            if p.step % b.checkpoint_every == 0 and p.step < b.total_steps:
                self.save_checkpoint()
            if stop is not None and stop.signal is not None:
                self.save_checkpoint()
                raise Preempted(stop.signal, p.step)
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
            row.update(self.actor_scorer.columns(self.agent, step, self.diversity_states.to(self.agent.device)))
        self.emit("eval", row)

    def emit(self, kind: str, row: dict[str, float]) -> None:
        """Append the row to its CSV, then hand it to every sink."""
        (self.run_dir.eval_log if kind == "eval" else self.run_dir.train_log).write(row)
        for sink in self.sinks:
            sink(kind, row)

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
        return self.agent.diversity(self.diversity_states.to(self.agent.device))

    def final_return(self) -> float:
        return final_return(self.eval_rows, self.budget.total_steps, self.budget.final_window)


# ----- the entry point --------------------------------------------------------------------------------
def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def to_config(cfg: DictConfig | Config) -> Config:
    return cfg if isinstance(cfg, Config) else OmegaConf.to_object(cfg)


def identity_of(cfg: Config, n_actors: int, device_type: str = "cpu") -> dict:
    """What makes two runs the same experiment: the resolved config without runtime-only keys, and the
    device type (CPU and CUDA draw different random streams; which GPU index does not matter)."""
    resolved = without_runtime_keys(OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True))
    if not resolved.get("compile"):  # added later: runs recorded before it existed keep their identity
        resolved.pop("compile", None)
    resolved["algo"] = without_later_keys_at_old_values(resolved["algo"])
    resolved["n_actors"] = n_actors
    if device_type != "cpu":  # absent means cpu: every run recorded before this key existed ran on the CPU
        resolved["device_type"] = device_type
    return resolved


def check_device_type(directory: RunDirectory, stored: dict | None, device: torch.device) -> None:
    """Refuse to resume (or skip) a CPU run on CUDA or the other way round, with the way out."""
    if stored is None or not isinstance(stored.get("identity"), dict):
        return
    before = stored["identity"].get("device_type", "cpu")
    if before != device.type:
        raise RunDirectoryConflict(
            f"{directory.path} holds a run trained on {before}; this launch would continue it on {device.type}. "
            f"CPU and CUDA draw different random streams, so resuming it there, or counting it as done, would "
            f"mix two experiments; nothing was changed. Rerun with device={before}, or give the {device.type} "
            f"runs their own directory (sweep=NAME).")


def default_run_dir(cfg: Config) -> Path:
    """Where Hydra would put this run (used when `run` is called without Hydra, e.g. from tests)."""
    tail = run_path(cfg.algo.name, cfg.env.name, cfg.beta, cfg.n_actors, cfg.algo.default_actors, cfg.seed)
    return Path(cfg.run_root) / cfg.sweep / tail


def hydra_run_dir() -> Path | None:
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir) if HydraConfig.initialized() else None


def run(cfg: DictConfig | Config, run_dir: str | Path | None = None, sinks: Sequence[RowSink] = ()) -> float:
    """Validate, then train (or resume from a verified checkpoint, or skip a completed or diverged run) in the
    run directory; the final return (NaN for a skipped diverged run). `sinks` receive every logged row (see
    RowSink). A refused launch changes nothing in the directory and leaves no .hydra_pending/ behind."""
    config = to_config(cfg)
    try:
        n_actors, device = validate(config)
    except ConfigError:
        made_by_hydra = None if run_dir else hydra_run_dir()
        if made_by_hydra is not None:  # Hydra made the directory before calling run: leave no trace of the refusal
            RunDirectory(made_by_hydra).remove_if_refused()
        raise
    directory = RunDirectory(run_dir or hydra_run_dir() or default_run_dir(config))
    identity = identity_of(config, n_actors, device.type)
    try:
        with directory.lock():
            check_device_type(directory, directory.read_result(), device)
            stored = directory.check_identity(identity)
            skipped = skip_reason(stored, config.retry)
            if skipped:
                directory.discard_hydra_files()
                print(f"skipped: {directory.path} {skipped}")
                return stored["final_return"] if stored.get("status") == "completed" else math.nan
            # verifies everything a resume reads, before anything is changed
            found = None if config.retry == "restart" else checkpoint.find(directory, identity)
            directory.adopt_hydra_files()
            with devices.placed(device, config.jobs_per_gpu) as placed:
                return _train_in(directory, config, n_actors, placed, identity, found, sinks)
    except CompactHydraException:  # busy, another experiment's files, a checkpoint that fails verification
        directory.discard_hydra_files()
        raise


def skip_reason(stored: dict | None, retry: str | None) -> str | None:
    """Why a rerun leaves the run alone: it completed (never trained again), or it diverged and no retry
    was asked for."""
    if stored is None:
        return None
    if stored.get("status") == "completed":
        return f"already completed (final return {stored['final_return']})"
    if stored.get("status") == "diverged" and retry is None:
        return (f"diverged ({stored.get('error')}); rerun with retry=diverged to resume it from its last good "
                "checkpoint, or retry=restart to start it again from step 0")
    return None


def _train_in(directory: RunDirectory, cfg: Config, n_actors: int, device: torch.device, identity: dict,
              found: checkpoint.Verified | None, sinks: Sequence[RowSink] = ()) -> float:
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    record = {"status": "running", "algo": cfg.algo.name, "env": cfg.env.name, "beta": cfg.beta,
              "n_actors": n_actors, "seed": cfg.seed, "sweep": cfg.sweep, "budget": cfg.budget.name,
              "final_return": None, "steps": 0, "total_steps": cfg.budget.total_steps, "wall_time_s": None,
              "env_steps_per_s": None, "error": None, "traceback": None, "device": str(device),
              "torch_threads": torch.get_num_threads(), **provenance(), "started_at": _now(), "finished_at": None,
              "identity": identity, "config": OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)}
    if found is not None:
        record["resumed_from"] = {"file": found.path.name, "step": found.step, "rejected": found.rejected}
    directory.write_result(record)
    trainer: Trainer | None = None
    with PreemptionGuard() as guard:
        try:
            trainer = Trainer(cfg, n_actors, device, directory, sinks)
            if found is not None:
                trainer.restore(found.state, found.header["replay"])
                checkpoint.set_aside_rejected(directory, found)
                for csv_log in (directory.eval_log, directory.train_log):
                    csv_log.trim_after(trainer.progress.step)
                for line in found.rejected:
                    print(f"warning: {line}", file=sys.stderr)
                fallback = f" (the previous good checkpoint, {found.path.name}; logs trimmed to it)"
                print(f"resuming {directory.path} from step {trainer.progress.step}"
                      + (fallback if found.path != directory.checkpoint_path else ""))
            else:
                directory.remove_checkpoint()  # retry=restart, or files of a save that never committed
                directory.eval_log.remove()
                directory.train_log.remove()
            with tracking.open_trackers(cfg, directory.path, trainer.progress.step) as trackers:
                trainer.sinks.append(trackers)
                trainer.train(stop=guard)
                trackers.summary({"final_return": trainer.final_return()})
        except Preempted as stop:
            record.update(status="interrupted", error=str(stop), steps=stop.step, finished_at=_now())
            _write_final_record(directory, record)
            print(f"{stop}: rerun the same command to resume {directory.path}")
            guard.pass_on(stop.signum)
        except StopRun as stop:
            record.update(status=stop.status, error=str(stop), steps=trainer.progress.step, finished_at=_now())
            _write_final_record(directory, record)
            if not cfg.keep_checkpoint:
                directory.remove_checkpoint()  # a stopped run is not resumed; its replay buffer can be GBs
            raise
        except BaseException as err:  # KeyboardInterrupt included: the record must say the run did not finish
            status = "diverged" if isinstance(err, Diverged) else "failed"
            record.update(status=status, error=f"{type(err).__name__}: {err}", traceback=traceback.format_exc(),
                          steps=trainer.progress.step if trainer else 0, finished_at=_now())
            _write_final_record(directory, record)
            raise
    result = trainer.final_return()
    checkpoint.save(directory.agent_path, trainer.agent.state_dict())
    record.update(status="completed", final_return=result, steps=trainer.progress.step,
                  wall_time_s=trainer.wall_time, env_steps_per_s=trainer.steps_per_second, finished_at=_now())
    directory.write_result(record)
    if not cfg.keep_checkpoint:
        directory.remove_checkpoint()  # agent.pt keeps the trained networks; the replay buffer can be GBs
    print(f"final return {result:.3f}  ({cfg.algo.name} on {cfg.env.name}, beta={cfg.beta}, "
          f"{n_actors} actor(s), seed {cfg.seed})\nrun directory: {directory.path}")
    return result


def _write_final_record(directory: RunDirectory, record: dict) -> None:
    """Record how the run ended; if even that fails (disk full), say so without hiding the first error."""
    try:
        directory.write_result(record)
    except OSError as err:
        print(f"could not update {directory.result_path}: {err}", file=sys.stderr)


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")

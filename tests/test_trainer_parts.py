"""The training loop driven by hand: rdr.loop.train.Trainer handed a small fake env and agent
(rdr.setup.build.RunParts), with a config built as a dataclass, no Hydra composition. What the loop does with them is
counted exactly."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import torch

from rdr.config.identity import identity_of
from rdr.config.schema import AlgoConfig, BudgetConfig, Config, EnvConfig
from rdr.loop.train import DIVERSITY_BATCH, Trainer
from rdr.setup.build import RunParts
from rdr.storage.buffer import ReplayBuffer
from rdr.storage.records import RunDirectory

EPISODE = 4  # steps of every episode of the fake env
SEED = 3


class CountingEnv(gym.Env):
    """Episodes of EPISODE steps; the reward is the action, so an evaluation's return tells which policy acted.
    It records the seeds it was reset with."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-100.0, 100.0, (1,), np.float32)

    def __init__(self) -> None:
        self.t, self.seeds = 0, []

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.seeds.append(seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return np.full(2, self.t, np.float32), float(action[0]), False, self.t == EPISODE, {}


class CountingAgent:
    """Acts with 0, evaluates with its update count as the action, and counts every call the loop makes."""

    n_actors = 1
    device = torch.device("cpu")

    def __init__(self) -> None:
        self.acts, self.eval_acts, self.buffer_sizes, self.episode_returns = 0, 0, [], []
        self.diagnostics = self  # one fake actor: its diagnostics are the diversity row alone

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        assert explore
        self.acts += 1
        return np.zeros(1, np.float32)

    def eval_act(self, obs: np.ndarray) -> np.ndarray:
        self.eval_acts += 1
        return np.array([len(self.buffer_sizes)], np.float32)

    def update(self, buffer: ReplayBuffer) -> dict[str, torch.Tensor]:
        self.buffer_sizes.append(buffer.size)
        return {"loss": torch.tensor(float(len(self.buffer_sizes)))}

    def on_episode_end(self, episode_return: float) -> None:
        self.episode_returns.append(episode_return)

    def diversity(self, obs: torch.Tensor) -> dict[str, float]:
        return {"states": float(obs.shape[0])}

    def state_dict(self) -> dict[str, torch.Tensor]:  # what a checkpoint holds of it
        return {"updates": torch.tensor(len(self.buffer_sizes))}


def config(**budget: int) -> Config:
    settings = {"total_steps": 30, "start_steps": 10, "eval_every": 10, "eval_episodes": 2, "final_window": 10,
                "checkpoint_every": 1000, "log_every": 5, **budget}
    return Config(algo=AlgoConfig(name="counting"), env=EnvConfig(name="counting", id="Counting-v0"),
                  budget=BudgetConfig(name="hand", **settings), seed=SEED, progress=False)


def trainer_of(cfg: Config, path: Path, sinks=()) -> Trainer:
    parts = RunParts(env=CountingEnv(), eval_env=CountingEnv(), make_eval_env=CountingEnv, agent=CountingAgent(),
                     buffer=ReplayBuffer(2, 1, cfg.budget.total_steps, torch.device("cpu")))
    return Trainer(cfg, parts, RunDirectory(path), identity_of(cfg, 1, "cpu"), sinks)


def test_the_loop_updates_after_the_start_steps_and_evaluates_on_the_budgets_schedule(tmp_path):
    rows = []
    trainer = trainer_of(config(), tmp_path, sinks=[lambda kind, row: rows.append((kind, row["step"]))])
    agent, steps_seen = trainer.agent, []
    trainer.train(after_step=lambda t: steps_seen.append(t.progress.step))

    assert steps_seen == list(range(1, 31))  # the check between two steps, after every step
    assert trainer.buffer.size == 30 and agent.acts == 20  # random actions through the start steps
    assert agent.buffer_sizes == list(range(11, 31))  # one update per env step past them, the new step stored
    assert len(agent.episode_returns) == 30 // EPISODE  # the last two steps are an episode not yet ended
    assert agent.episode_returns[3:] == [0.0] * 4  # episodes 4 to 7 ran past the start steps, acting with 0

    train_rows = pd.read_csv(tmp_path / "train.csv")
    assert list(train_rows["update"]) == [5, 10, 15, 20] and list(train_rows["step"]) == [15, 20, 25, 30]
    assert list(train_rows["loss"]) == [5.0, 10.0, 15.0, 20.0]

    evals = pd.read_csv(tmp_path / "eval.csv")
    assert list(evals["step"]) == [10, 20, 30]
    # each evaluation: 2 episodes of EPISODE steps acting with the updates so far (0, 10, 20), never counted
    assert list(evals["return_mean"]) == [0.0, 10.0 * EPISODE, 20.0 * EPISODE]
    assert agent.eval_acts == 3 * 2 * EPISODE and set(evals["states"]) == {DIVERSITY_BATCH}
    assert trainer.eval_env.seeds == [SEED + 100, None] * 3  # reseeded at every evaluation
    assert trainer.env.seeds[0] == SEED and set(trainer.env.seeds[1:]) == {None}
    assert trainer.final_return() == 20.0 * EPISODE  # the final window holds the evaluation at step 30 only
    assert [r for r in rows if r[0] == "eval"] == [("eval", 10), ("eval", 20), ("eval", 30)]
    assert len(rows) == 4 + 3  # every row, to every sink


def test_checkpoints_on_the_budgets_cadence_but_not_at_the_last_step(tmp_path):
    trainer = trainer_of(config(checkpoint_every=10), tmp_path)
    saved = []
    trainer.save_checkpoint = lambda: saved.append(trainer.progress.step)
    trainer.train()
    assert saved == [10, 20]  # the completed run writes agent.pt instead


def test_a_log_cut_under_the_run_is_put_back_at_the_next_checkpoint_with_one_warning(tmp_path, capsys):
    """The checkpoint must vouch for the rows the run logged: eval.csv cut to its header between two checkpoints is
    rewritten before the second one, and said once; train.csv, untouched, is not mentioned."""
    trainer = trainer_of(config(checkpoint_every=10), tmp_path)
    trainer.save_checkpoint = lambda: None  # the first 20 steps: no checkpoint
    trainer.budget.total_steps = 20
    trainer.train()
    logged = (tmp_path / "eval.csv").read_bytes()
    (tmp_path / "eval.csv").write_text(logged.decode().splitlines()[0] + "\n")
    del trainer.save_checkpoint
    trainer.save_checkpoint()
    assert (tmp_path / "eval.csv").read_bytes() == logged
    warnings = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert warnings == [f"warning: {tmp_path / 'eval.csv'} was changed while the run ran; rewritten with the rows "
                        "the run logged"]
    trainer.save_checkpoint()  # nothing changed since: no warning
    assert "warning:" not in capsys.readouterr().err

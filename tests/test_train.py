"""The shared loop and the run directory: determinism, resume, skip, refusal, failure, validation."""

import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
from helpers import ROOT, SMOKE, compose_config

import rdr.loop.train as train
import rdr.run.lifecycle as lifecycle
from rdr.config.identity import RunDirectoryConflict, identity_of
from rdr.envs import make_env
from rdr.setup.build import run_parts
from rdr.setup.validation import ConfigError, validate
from rdr.storage.records import RunDirectory

TIMING = ["wall_time_s", "env_steps_per_s"]


def read_eval(path: Path) -> pd.DataFrame:
    return pd.read_csv(path / "eval.csv").drop(columns=TIMING)


def digest(directory: Path) -> dict[str, str]:
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_compiled_runs_are_deterministic_and_have_their_own_identity(tiny, tmp_path):
    """compile=true with inductor (about a minute to compile): same seed, same numbers; its own identity."""
    cfg = tiny("compile=true")
    lifecycle.run(cfg, tmp_path / "a")
    lifecycle.run(cfg, tmp_path / "b")
    pd.testing.assert_frame_equal(read_eval(tmp_path / "a"), read_eval(tmp_path / "b"))
    assert json.loads((tmp_path / "a" / "result.json").read_text())["config"]["compile"] is True
    with pytest.raises(RunDirectoryConflict, match="compile: stored True"):
        lifecycle.run(tiny(), tmp_path / "a")


def test_sinks_receive_every_logged_row_as_written_to_the_csv(tiny, tmp_path):
    rows: dict[str, list[dict]] = {"train": [], "eval": []}
    lifecycle.run(tiny(), tmp_path, sinks=[lambda kind, row: rows[kind].append(dict(row))])
    for kind in ("train", "eval"):
        csv = pd.read_csv(tmp_path / f"{kind}.csv")
        assert len(rows[kind]) == len(csv) > 0
        pd.testing.assert_frame_equal(pd.DataFrame(rows[kind])[csv.columns], csv, check_dtype=False)


def test_same_config_gives_identical_eval_csv(tiny, tmp_path):
    cfg = tiny()
    lifecycle.run(cfg, tmp_path / "a")
    lifecycle.run(cfg, tmp_path / "b")
    a, b = read_eval(tmp_path / "a"), read_eval(tmp_path / "b")
    assert len(a) == 3 and list(a["step"]) == [100, 200, 300]
    pd.testing.assert_frame_equal(a, b)
    for name in ("phi_cosine", "action_distance", "dead_frac_0", "dead_frac_1"):
        assert name in a.columns
    result = json.loads((tmp_path / "a" / "result.json").read_text())
    assert result["status"] == "completed" and result["steps"] == 300
    assert result["final_return"] == pytest.approx(a["return_mean"].iloc[-1])
    assert result["n_actors"] == 2 and result["config"]["algo"]["nu"] == 0.1
    train_log = pd.read_csv(tmp_path / "a" / "train.csv")
    assert {"critic_loss", "actor_loss", "rdr_loss"} <= set(train_log.columns)
    stored = np.load(tmp_path / "a" / "trajectories" / "step300.npz", allow_pickle=False)
    assert stored["positions"].shape[:2] == (4, 3)  # 1 + 3 perturbed starts; 2 actors + the evaluation policy
    np.testing.assert_allclose(stored["positions"][0, :, 0], 0.0)  # 2DNav-v1 starts at the origin


def test_evaluation_never_touches_training(tiny, tmp_path):
    """Evaluation has its own env and RNGs: more evaluation episodes leave training unchanged."""
    lifecycle.run(tiny("budget.eval_episodes=1"), tmp_path / "a")
    lifecycle.run(tiny("budget.eval_episodes=3"), tmp_path / "b")
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "a" / "train.csv"),
                                  pd.read_csv(tmp_path / "b" / "train.csv"))
    assert json.loads((tmp_path / "b" / "result.json").read_text())["steps"] == 300


def test_every_evaluation_reseeds_the_evaluation_env(tiny, tmp_path):
    """As sfujim/TD3's eval_policy: each evaluation starts from seed + 100, so a fixed policy evaluated at two
    steps meets the same tasks. Random goals and a policy that stands still: return = -50 ||goal||."""
    cfg = lifecycle.to_config(tiny("env.task_mode=per_episode", "budget.total_steps=200", "budget.eval_episodes=3",
                               "seed=7"))
    trainer = train.Trainer(cfg, run_parts(cfg, 2, torch.device("cpu")), RunDirectory(tmp_path),
                            identity_of(cfg, 2, "cpu"))
    trainer.agent.eval_act = lambda obs: np.zeros(2, np.float32)
    trainer.train()
    rows = pd.read_csv(tmp_path / "eval.csv")
    returns = rows[[f"return_{i}" for i in range(3)]].to_numpy()
    assert list(rows["step"]) == [100, 200]
    rng = np.random.default_rng(7 + 100)  # gymnasium's reset(seed=s) generator
    goals = [rng.uniform(-0.5, 0.5, size=2) for _ in range(3)]  # one goal per episode
    np.testing.assert_allclose(returns, [[-50 * np.linalg.norm(g) for g in goals]] * 2, rtol=1e-12)


def test_evaluations_of_a_mujoco_task_start_from_the_same_noisy_states():
    """Hopper's reset noise: the episodes of one evaluation differ, two evaluations repeat each other."""
    env = make_env("Hopper-v5", 100, max_episode_steps=20)

    class Fixed:  # a deterministic policy that reacts to the state
        def eval_act(self, obs):
            return np.tanh(obs[:3])

    first, second = (train.evaluate(Fixed(), env, 2, seed=100) for _ in range(2))
    assert first == second and first[0] != first[1]


def test_completed_run_is_skipped_and_a_different_config_refused(tiny, tmp_path, capsys):
    run_dir = tmp_path / "run"
    first = lifecycle.run(tiny(), run_dir)
    out = capsys.readouterr().out
    assert out.index(f"run directory: {run_dir}\n") < out.index("final return")  # named when the run starts
    assert "(darc on nav2d_v1, beta=0.001, 2 actors, seed 0)" in out
    before = digest(run_dir)
    assert lifecycle.run(tiny(), run_dir) == first
    assert capsys.readouterr().out == f"skipped: {run_dir} already completed (final return {first:.3f})\n"
    with pytest.raises(RunDirectoryConflict, match=r"algo.actor_lr: stored 0.001, requested 0.0005"):
        lifecycle.run(tiny("algo.actor_lr=0.0005"), run_dir)
    assert digest(run_dir) == before
    # runtime-only keys do not make another experiment
    assert lifecycle.run(tiny("threads=2"), run_dir) == first


def test_interrupted_run_resumes_to_the_uninterrupted_result(tiny, tmp_path, monkeypatch):
    cfg = tiny()
    lifecycle.run(cfg, tmp_path / "whole")

    original = train.Trainer.log_eval
    def crash_at_second_eval(self, *args):
        if self.progress.step == 200:
            raise KeyboardInterrupt  # a second Ctrl-C at step 200, before its checkpoint: the last is step 100
        original(self, *args)

    monkeypatch.setattr(train.Trainer, "log_eval", crash_at_second_eval)
    with pytest.raises(KeyboardInterrupt):
        lifecycle.run(cfg, tmp_path / "cut")
    record = json.loads((tmp_path / "cut" / "result.json").read_text())
    assert record["status"] == "interrupted" and "the last checkpoint is step 100" in record["error"]
    monkeypatch.setattr(train.Trainer, "log_eval", original)
    lifecycle.run(cfg, tmp_path / "cut")
    assert {"actor1_return_mean", "actor1_q", "unit_overlap_l2"} <= set(read_eval(tmp_path / "cut").columns)
    pd.testing.assert_frame_equal(read_eval(tmp_path / "whole"), read_eval(tmp_path / "cut"))
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "whole" / "train.csv"),
                                  pd.read_csv(tmp_path / "cut" / "train.csv"))


def test_another_checkpoint_or_log_cadence_resumes_a_run_stored_with_the_old_identity(tiny, tmp_path, monkeypatch):
    """budget.checkpoint_every and budget.log_every are not part of a run's identity, and a run directory written
    before that (its identity holds both) is resumed, not refused, with other values."""
    original = train.Trainer.log_eval

    def crash_at_last_eval(self, *args):
        if self.progress.step == 300:
            raise KeyboardInterrupt  # after the checkpoint at step 200
        original(self, *args)

    monkeypatch.setattr(train.Trainer, "log_eval", crash_at_last_eval)
    with pytest.raises(KeyboardInterrupt):
        lifecycle.run(tiny(), tmp_path)
    monkeypatch.setattr(train.Trainer, "log_eval", original)
    record = json.loads((tmp_path / "result.json").read_text())
    assert "checkpoint_every" not in record["identity"]["budget"]
    record["identity"]["budget"].update(checkpoint_every=100, log_every=20)  # as the earlier code stored it
    (tmp_path / "result.json").write_text(json.dumps(record))
    lifecycle.run(tiny("budget.checkpoint_every=50", "budget.log_every=40"), tmp_path)
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["status"] == "completed" and "checkpoint_every" not in result["identity"]["budget"]
    assert list(read_eval(tmp_path)["step"]) == [100, 200, 300]
    updates = list(pd.read_csv(tmp_path / "train.csv")["update"])
    assert updates == [20, 40, 60, 80, 100, 120, 160, 200]  # every 20 updates up to the checkpoint, then every 40


def test_failed_run_records_the_traceback(tiny, tmp_path, monkeypatch):
    def explode(self, buffer):
        raise RuntimeError("boom in update")

    monkeypatch.setattr("rdr.algos.darc.DARC.update", explode)
    with pytest.raises(RuntimeError, match="boom"):
        lifecycle.run(tiny(), tmp_path)
    record = json.loads((tmp_path / "result.json").read_text())
    assert record["status"] == "failed" and "boom in update" in record["traceback"]


class EndsAtSeven(gym.Env):
    """Terminates on its 7th step; under a 5-step TimeLimit it is truncated instead."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(2, self.t / 10, np.float32), 1.0, self.t == 7, False, {}


gym.register("RDRTest/EndsAtSeven-v0", entry_point=EndsAtSeven)


@pytest.mark.parametrize(("horizon", "not_done_at_episode_end"), [(10, 0.0), (5, 1.0)])
def test_termination_masks_the_bootstrap_and_truncation_does_not(tiny, horizon, not_done_at_episode_end, tmp_path):
    cfg = lifecycle.to_config(tiny("env.id=RDRTest/EndsAtSeven-v0", "env.task_mode=null",
                               f"env.max_episode_steps={horizon}", "budget.total_steps=120",
                               "budget.start_steps=100", "budget.eval_every=20", "budget.final_window=20"))
    trainer = train.Trainer(cfg, run_parts(cfg, 2, torch.device("cpu")), RunDirectory(tmp_path),
                            identity_of(cfg, 2, "cpu"))
    trainer.train()
    length = min(horizon, 7)
    not_done = trainer.buffer.data["not_done"][: trainer.buffer.size].numpy()
    ends = np.arange(length - 1, len(not_done), length)
    assert np.all(not_done[ends] == not_done_at_episode_end)
    assert np.all(np.delete(not_done, ends) == 1.0)


@pytest.mark.parametrize(("overrides", "message"), [
    (["beta=-0.1"], "beta=-0.1: must be >= 0"),
    (["algo=td3", "beta=0.001"], "RDR compares an actor"),
    (["n_actors=1"], "n_actors=1: darc takes 2 or more actors"),
    (["algo=td3", "beta=0", "n_actors=2"], "td3 takes exactly 1 actors"),
    (["budget.start_steps=300"], "budget.start_steps=300 must be below budget.total_steps=300"),
    (["budget.eval_every=200"], "leaves no evaluation in the final window"),
    (["device=tpu"], "use auto, cpu, cuda or cuda:N"),
    (["env.id=RDR/Nope-v0"], "unknown env id 'RDR/Nope-v0'"),
    (["env.task_mode=sometimes"], "task_mode"),
    (["algo=sac", "beta=0", "n_actors=1", "compile=true"], "compile=true: algo=sac does not support it"),
    (["beta=inf"], r"beta=inf: must be a finite number"),
    (["algo.tau=nan"], r"algo.tau=nan: must be a finite number"),
    (["env=nav2d_v2", "+env.kwargs.obstacle_penalty=-inf"], r"env.kwargs.obstacle_penalty=-inf: must be a finite"),
    (["seed=-1"], r"seed=-1: a seed must be an integer in \[0, 4294967295\]"),
    (["seed=4294967296"], r"seed=4294967296: a seed must be an integer in \[0, 4294967295\]"),
    (["env.task_mode=per_seed", "+env.kwargs.task_seed=-3"], r"env.kwargs.task_seed=-3: a seed must be an integer"),
    (["algo=ccep", "algo.eval_rule=mean_action"],  # TEEN's rule, not CCEP's
     r"algo.eval_rule='mean_action': choose one of \['argmax_q', 'context0'\]"),
    (["actor_eval_episodes=2"], r"actor_eval_episodes=2: must lie in \[0, budget.eval_episodes=1\]"),
    (["actor_eval_every=0"], "actor_eval_every=0: must be >= 1 or null"),
])
def test_bad_input_is_refused_before_any_compute(tiny, tmp_path, overrides, message):
    with pytest.raises(ConfigError, match=message):
        lifecycle.run(tiny(*overrides), tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_a_refused_launch_leaves_no_trace_in_the_directory_hydra_made(tiny, tmp_path, monkeypatch):
    fresh, earlier = tmp_path / "fresh", tmp_path / "earlier"
    for made in (fresh, earlier):
        (made / ".hydra_pending").mkdir(parents=True)
        (made / ".hydra_pending" / "overrides.yaml").write_text("- seed=-1\n")
        (made / "launch.log").write_text("")
    (earlier / "result.json").write_text("{}")  # an earlier run's record stays, with its log
    for made in (fresh, earlier):
        monkeypatch.setattr(lifecycle, "hydra_run_dir", lambda made=made: made)
        with pytest.raises(ConfigError, match="seed=-1"):
            lifecycle.run(tiny("seed=-1"))
    assert not fresh.exists()
    assert sorted(p.name for p in earlier.iterdir()) == ["launch.log", "result.json"]


def test_the_largest_seed_is_accepted(tiny):
    assert validate(lifecycle.to_config(tiny("seed=4294967295")))[0] == 2


def test_unknown_algorithm_lists_the_choices():
    from hydra.errors import MissingConfigException

    with pytest.raises(MissingConfigException, match="darc"):
        compose_config("algo=nonsense")


def test_a_run_whose_stderr_is_a_file_logs_one_line_per_evaluation_not_a_bar(tmp_path):
    log = tmp_path / "run.log"
    with open(log, "w") as stderr:
        done = subprocess.run([sys.executable, str(ROOT / "launch.py"), *SMOKE, "progress=true",
                               f"run_root={tmp_path / 'runs'}"], cwd=tmp_path, stderr=stderr, stdout=subprocess.PIPE,
                              text=True, timeout=600)
    text = log.read_text()
    assert done.returncode == 0, text[-3000:]
    assert "\r" not in text and "Traceback" not in text
    steps = re.findall(r"^darc nav2d_v1: step (\d+)/300 \(\d+%\), eval -?\d+\.\d\d, \d+ steps/s", text, re.M)
    assert steps == ["100", "200", "300"], text
    assert text.count("left") == 2  # none after the last evaluation

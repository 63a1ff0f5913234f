"""Tracking backends (rdr/recording/tracking.py) with the real libraries: one tiny run killed with SIGKILL after its
second checkpoint and resumed, logging to TensorBoard, W&B (offline) and MLflow at once; every assertion reads it back
with the backend's own client: each step once, with the values of the attempt that wrote the CSV files."""

import contextlib
import json
import logging
import os
import struct
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from helpers import TINY, compose_config
from hydra.errors import MissingConfigException

import rdr.run.lifecycle as lifecycle
from rdr.config.identity import identity_of
from rdr.loop.train import Diverged
from rdr.recording import tracking
from rdr.run.outcomes import StopRun, status_of
from rdr.run.signals import Preempted
from rdr.setup.validation import ConfigError, validate
from rdr.storage.run_record import Status

ALL = "logger=[csv,tensorboard,wandb,mlflow]"
KILL_AT = 260  # train rows every 20 updates: 220 and 240 are logged after the checkpoint at 200, then SIGKILL
KILLED_RUN = f"""
import os, signal, sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
from helpers import TINY, compose_config
import rdr.run.lifecycle as lifecycle, rdr.loop.train as train
log_train = train.Trainer.log_train
def kill_at(self, logs):
    if self.progress.step >= {KILL_AT}:
        os.kill(os.getpid(), signal.SIGKILL)  # no handler, no finally, no atexit: as the OOM killer
    log_train(self, logs)
train.Trainer.log_train = kill_at
lifecycle.run(compose_config(*TINY, sys.argv[1], "run_root=" + sys.argv[2], "sweep=trk"), sys.argv[3])
"""


def wandb_env(monkeypatch, root: Path) -> None:
    for var in ("WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):  # nothing outside the test's directory
        monkeypatch.setenv(var, str(root / var))


@pytest.fixture(scope="module")
def resumed(tmp_path_factory) -> Path:
    """The run directory of a run killed with SIGKILL at step 260 and resumed from its checkpoint at 200."""
    root = tmp_path_factory.mktemp("tracked")
    cfg = lifecycle.to_config(compose_config(*TINY, ALL, f"run_root={root}", "sweep=trk"))
    run_dir = lifecycle.default_run_dir(cfg)
    with pytest.MonkeyPatch.context() as mp:
        wandb_env(mp, root)
        killed = subprocess.run([sys.executable, "-c", KILLED_RUN, ALL, str(root), str(run_dir)],
                                env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True,
                                timeout=600)
        assert killed.returncode == -9, killed.stderr[-2000:]
        assert max(pd.read_csv(run_dir / "train.csv")["step"]) == 240  # rows past the checkpoint died with it
        lifecycle.run(cfg, run_dir)
    return run_dir


def run_root_of(run_dir: Path) -> Path:
    """The run root above a run directory of sweep `trk` (the run path's depth is rdr.config.schema.run_path's)."""
    return next(parent.parent for parent in run_dir.parents if parent.name == "trk")


def csv_points(run_dir: Path) -> set[tuple[str, int, float]]:
    """(tag, step, value) of every value in train.csv and eval.csv, tagged as the backends tag them."""
    points = set()
    for kind in ("train", "eval"):
        frame = pd.read_csv(run_dir / f"{kind}.csv")
        for row in frame.to_dict("records"):
            points |= {(f"{kind}/{k}", int(row["step"]), float(v)) for k, v in row.items() if k != "step"}
    return points


def close(a: set, b: set) -> bool:
    """Equal sets of (tag, step, value), values compared to float32 (TensorBoard stores float32)."""
    return sorted((t, s) for t, s, _ in a) == sorted((t, s) for t, s, _ in b) and all(
        abs(x[2] - y[2]) <= 1e-6 * max(1.0, abs(x[2])) for x, y in zip(sorted(a), sorted(b)))


def test_the_resumed_run_completed_and_its_csv_has_every_row_once(resumed):
    record = json.loads((resumed / "result.json").read_text())
    assert record["status"] == "completed" and record["resumed_from"]["step"] == 200
    steps = pd.read_csv(resumed / "train.csv")["step"]
    assert steps.is_unique and set(steps) >= {220, 240, 260}
    assert "logger" not in record["identity"]  # a runtime key: choosing another logger resumes the same run
    assert set(record) >= {"git_dirty", "git_diff_sha256", "python", "platform", "hostname", "slurm"}


def test_tensorboard_events_equal_the_csv_rows_without_duplicated_steps(resumed):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    assert len(list(resumed.glob("events.out.tfevents.*"))) == 2  # one file per attempt
    events = EventAccumulator(str(resumed), size_guidance={"scalars": 0})
    events.Reload()
    tags = [t for t in events.Tags()["scalars"] if t != "final_return"]
    points = {(tag, e.step, e.value) for tag in tags for e in events.Scalars(tag)}
    for tag in tags:
        steps = [e.step for e in events.Scalars(tag)]
        assert len(steps) == len(set(steps)), f"{tag} has duplicated steps {steps}"
    assert close(points, csv_points(resumed))
    (final,) = events.Scalars("final_return")
    assert final.value == pytest.approx(json.loads((resumed / "result.json").read_text())["final_return"])


def wandb_records(path: Path):
    """The protobuf records of an offline W&B run file (LevelDB log format: 32 KiB blocks, 7-byte headers)."""
    from wandb.proto.wandb_internal_pb2 import Record

    data, block, pos, parts = path.read_bytes(), 32768, 7, b""
    assert data[:4] == b":W&B"
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a header is padding
            pos += block - pos % block
            continue
        _, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        parts += data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind in (1, 4):  # a full record, or the last fragment of one
            yield Record.FromString(parts)
            parts = b""


def key_of(item) -> str:
    return item.key or "/".join(item.nested_key)


def wandb_points(files) -> list[tuple[str, int, float]]:
    """(key, env_step, value) of every train/ and eval/ value in the W&B run files, repeats kept."""
    points = []
    for file in files:
        for record in wandb_records(file):
            if record.HasField("history"):
                row = {key_of(item): json.loads(item.value_json) for item in record.history.item}
                points += [(k, int(row["env_step"]), float(v)) for k, v in row.items()
                           if k.startswith(("train/", "eval/"))]
    return points


def test_wandb_offline_runs_share_one_id_and_hold_the_metrics_and_config(resumed):
    files = sorted((resumed / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(files) == 2 and {f.name for f in files} == {f"run-{tracking.wandb_id(resumed)}.wandb"}
    config = {}
    for file in files:
        for record in wandb_records(file):
            if record.HasField("run"):  # the run record carries the config given to wandb.init
                config.update({key_of(item): json.loads(item.value_json) for item in record.run.config.update})
    points = wandb_points(files)
    # each step once over both attempts' files, with the surviving attempt's values (timing columns included)
    assert len({(k, step) for k, step, _ in points}) == len(points)
    assert close(set(points), csv_points(resumed))
    assert config["algo"]["hidden"] == [32, 32] and config["budget"]["total_steps"] == 300
    assert config["sweep"] == "trk"


def test_mlflow_holds_one_run_with_the_metrics_once_and_the_config_as_params(resumed):
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{run_root_of(resumed) / 'mlflow.db'}")
    (experiment,) = [e for e in client.search_experiments() if e.name == "trk"]
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.info.status == "FINISHED"
    assert run.info.run_name == resumed.relative_to(run_root_of(resumed) / "trk").as_posix()
    assert run.data.tags[tracking.MLFLOW_RUN_TAG] == str(resumed)
    assert run.data.params["algo.hidden"] == "[32, 32]" and run.data.params["budget.total_steps"] == "300"
    points = set()
    for key in run.data.metrics:
        history = client.get_metric_history(run.info.run_id, key)
        assert len({m.step for m in history}) == len(history), f"{key} has duplicated steps"
        if key != "final_return":
            points |= {(key, m.step, m.value) for m in history}
    assert close(points, csv_points(resumed))


def test_after_a_hard_kill_wandb_logs_again_the_rows_the_dead_attempt_never_saved(tmp_path, monkeypatch):
    """An attempt that finished at step 40 left its rows in its offline file; the killed attempt after it saved none:
    the next attempt, resuming from a checkpoint at 80, first logs the rows in (40, 80] from the CSV files, once."""
    wandb_env(monkeypatch, tmp_path)
    cfg = lifecycle.to_config(compose_config(*TINY, "logger=[csv,wandb]", f"run_root={tmp_path}", "sweep=trk"))
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    pd.DataFrame({"step": [20, 40, 60, 80], "update": [1, 2, 3, 4], "loss": [0.5, 0.4, 0.3, 0.2]}).to_csv(
        run_dir / "train.csv", index=False)
    pd.DataFrame({"step": [40, 80], "return_mean": [-3.0, -2.0]}).to_csv(run_dir / "eval.csv", index=False)
    with tracking.open_trackers(cfg, run_dir, 40, status_of):  # the earlier attempt: logs the rows to 40, finishes
        pass
    (run_dir / tracking.WANDB_SAVED).unlink()  # W&B's own file is what counts offline
    with pytest.raises(RuntimeError), tracking.open_trackers(cfg, run_dir, 80, status_of) as trackers:
        trackers("train", {"step": 100, "update": 5, "loss": 0.1})  # not committed by a checkpoint: never sent
        raise RuntimeError("the attempt fails")
    assert (run_dir / tracking.WANDB_SAVED).read_text() == "80"
    files = sorted(run_dir.glob("wandb/offline-run-*/run-*.wandb"), key=lambda f: f.stat().st_mtime)
    keys = ("env_step", "train/loss", "eval/return_mean")
    logged = [[{key_of(i): json.loads(i.value_json) for i in r.history.item if key_of(i) in keys}
               for r in wandb_records(file) if r.HasField("history")] for file in files]
    assert logged == [[{"env_step": 20, "train/loss": 0.5}, {"env_step": 40, "train/loss": 0.4},
                       {"env_step": 40, "eval/return_mean": -3.0}],
                      [{"env_step": 60, "train/loss": 0.3}, {"env_step": 80, "train/loss": 0.2},
                       {"env_step": 80, "eval/return_mean": -2.0}]]


# ----- without a run ------------------------------------------------------------------------------------
class Broken:
    deferred = False

    def __init__(self) -> None:
        self.closed = None

    def log(self, kind, row):
        raise OSError(28, "No space left on device")

    def summary(self, values):
        pass

    def close(self, status):
        self.closed = status


class Recorder(Broken):
    def __init__(self) -> None:
        super().__init__()
        self.rows = []

    def log(self, kind, row):
        self.rows.append((kind, row["step"]))


def test_a_backend_failing_mid_run_warns_once_and_the_others_go_on(caplog):
    broken, recorder = Broken(), Recorder()
    with caplog.at_level(logging.WARNING, logger="rdr.recording.tracking"), tracking.Trackers(
            {"wandb": broken, "tensorboard": recorder}, status_of) as trackers:
        for step in (10, 20, 30):
            trackers("train", {"step": step, "loss": 1.0})
    assert [r.getMessage() for r in caplog.records if "logger=wandb" in r.getMessage()] == [
        "logger=wandb: logging failed at step 10 (OSError: [Errno 28] No space left on device); the run goes on "
        "without it, train.csv and eval.csv stay complete"]
    assert broken.closed == "failed" and recorder.rows == [("train", 10), ("train", 20), ("train", 30)]
    assert recorder.closed == "completed"


class Deferred(Recorder):
    deferred = True


@pytest.mark.parametrize(("error", "status", "sent"), [
    (RuntimeError, "failed", [20]), (KeyboardInterrupt, "interrupted", [20]), (None, "completed", [20, 40]),
    (lambda: StopRun(Status.PRUNED, "below the threshold"), "pruned", [20, 40]),
    (lambda: Diverged("actor loss is nan"), "diverged", [20]), (lambda: Preempted(15, 20), "interrupted", [20]),
    (lambda: SystemExit(3), "failed", [20])])  # as result.json records it (rdr.run.outcomes.ENDINGS)
def test_writers_are_closed_with_the_way_the_run_ended_and_get_only_committed_rows(error, status, sent):
    """A deferred backend (W&B, MLflow) gets the rows a checkpoint committed; the rest only if the run ended for good
    (completed, or pruned: not failed, so the tuner's pruned trials are not counted as crashes)."""
    recorder, deferred = Recorder(), Deferred()
    with pytest.raises(BaseException) if error else contextlib.nullcontext(), \
            tracking.Trackers({"tensorboard": recorder, "mlflow": deferred}, status_of) as trackers:
        trackers("train", {"step": 20})
        trackers.commit(20)
        trackers("train", {"step": 40})
        if error:
            raise error()
    assert recorder.closed == deferred.closed == status
    assert recorder.rows == [("train", 20), ("train", 40)] and [step for _, step in deferred.rows] == sent



@pytest.mark.parametrize("backend", ["tensorboard", "wandb", "mlflow"])
def test_a_missing_extra_is_refused_before_compute_naming_it(backend, tiny, monkeypatch):
    monkeypatch.setitem(sys.modules, backend, None)  # as if not installed
    with pytest.raises(ConfigError, match=rf'logger={backend} needs the {backend} package: pip install -e '
                                          rf'"\.\[{backend}\]"'):
        validate(lifecycle.to_config(tiny(f"logger=[csv,{backend}]")))


def test_an_unwritable_tracking_directory_is_refused_naming_the_key(tiny, tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match=r"logger\.wandb\.dir: .*file/wandb cannot be created, .*file is not a dir"):
        validate(lifecycle.to_config(tiny("logger=wandb", f"logger.wandb.dir={tmp_path / 'file' / 'wandb'}")))
    with pytest.raises(ConfigError, match=r"logger\.mlflow\.tracking_uri: .*file is not a directory"):
        validate(lifecycle.to_config(tiny("logger=mlflow", f"logger.mlflow.tracking_uri=sqlite:///{tmp_path}/file/m.db")))
    with pytest.raises(ConfigError, match="logger.wandb.mode='cloud': use one of offline, online, disabled"):
        validate(lifecycle.to_config(tiny("logger=wandb", "logger.wandb.mode=cloud")))


def test_an_unknown_logger_is_refused_at_compose_time_naming_the_group():
    with pytest.raises(MissingConfigException, match="logger=tb: no such logger option"):
        compose_config(*TINY, "logger=[csv,tb]")


def test_the_logger_is_not_part_of_the_run_identity():  # nor a run-path segment: RUNTIME_KEYS (test_launch)
    plain, tracked = compose_config(*TINY), compose_config(*TINY, ALL)
    assert identity_of(lifecycle.to_config(plain), 2) == identity_of(lifecycle.to_config(tracked), 2)


# ----- python -m analysis export: runs that finished before the logger was added --------------------------------
def test_export_sends_a_finished_runs_rows_to_every_backend_once(resumed, tmp_path, monkeypatch, capsys):
    """A copy of the resumed run's CSV files and record, which no backend has seen, is exported twice; each backend,
    read back with its own client, holds every row once. The live-tracked run itself gets nothing more."""
    from mlflow import MlflowClient
    from synthetic_runs import write_run
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from analysis.cli import main

    for var in ("WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(var, str(tmp_path / var))
    copy = tmp_path / "runs" / resumed.relative_to(run_root_of(resumed))
    copy.mkdir(parents=True)
    for name in ("train.csv", "eval.csv", "result.json"):
        (copy / name).write_bytes((resumed / name).read_bytes())
    write_run(tmp_path / "runs" / "trk", "darc", "nav2d_v1", 0.5, 9, final=None, status="running")  # left out
    final = json.loads((copy / "result.json").read_text())["final_return"]

    with monkeypatch.context() as hidden:  # a missing extra: refused before anything is sent
        hidden.setitem(sys.modules, "tensorboard", None)
        assert main(["export", str(tmp_path / "runs"), ALL]) == 1
    refusal = capsys.readouterr().err
    assert 'logger=tensorboard needs the tensorboard package: pip install -e ".[tensorboard]"' in refusal
    assert not list(copy.glob("events.*")) and not (copy / "wandb").exists()

    skip = compose_config(*TINY, "logger=[csv,tensorboard]", f"run_root={tmp_path / 'runs'}", "sweep=trk")
    assert lifecycle.run(skip, copy) == final
    assert f"logger=tensorboard lacks rows of this run (it completed before the logger was added): python -m " \
           f"analysis export {copy} logger=[tensorboard]" in capsys.readouterr().out
    assert main(["export", str(tmp_path / "runs"), ALL]) == 0
    rows = len(pd.read_csv(copy / "train.csv")) + len(pd.read_csv(copy / "eval.csv"))
    assert capsys.readouterr().out == (f"1 finished run: tensorboard: {rows} rows of 1 run; wandb: {rows} rows of 1 "
                                       f"run; mlflow: {rows} rows of 1 run; 1 unfinished run left out (tracked when "
                                       "they resume)\n")
    assert main(["export", str(tmp_path / "runs"), ALL]) == 0  # again: nothing is sent twice
    assert "nothing to send: tensorboard, wandb, mlflow already hold every row" in capsys.readouterr().out
    lifecycle.run(skip, copy)
    assert "lacks" not in capsys.readouterr().out

    (events,) = copy.glob("events.out.tfevents.*")
    reader = EventAccumulator(str(copy), size_guidance={"scalars": 0})
    reader.Reload()
    tags = [t for t in reader.Tags()["scalars"] if t != "final_return"]
    assert close({(tag, e.step, e.value) for tag in tags for e in reader.Scalars(tag)}, csv_points(copy))
    assert all(len({e.step for e in reader.Scalars(t)}) == len(reader.Scalars(t)) for t in tags)
    assert [e.value for e in reader.Scalars("final_return")] == [pytest.approx(final)]

    (file,) = copy.glob("wandb/offline-run-*/run-*.wandb")
    assert file.name == f"run-{tracking.wandb_id(copy)}.wandb"
    history = [{key_of(i): json.loads(i.value_json) for i in r.history.item} for r in wandb_records(file)
               if r.HasField("history")]
    points = [(k, int(row["env_step"]), float(v)) for row in history for k, v in row.items()
              if k.startswith(("train/", "eval/"))]
    assert len(points) == len(set(points)) and close(set(points), csv_points(copy))

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'runs' / 'mlflow.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name("trk").experiment_id])
    assert run.data.tags[tracking.MLFLOW_RUN_TAG] == str(copy) and run.info.status == "FINISHED"
    points = [(key, m.step, m.value) for key in run.data.metrics if key != "final_return"
              for m in client.get_metric_history(run.info.run_id, key)]
    assert len(points) == len(set(points)) and close(set(points), csv_points(copy))
    assert [m.value for m in client.get_metric_history(run.info.run_id, "final_return")] == [pytest.approx(final)]

    live = sorted(resumed.rglob("*"))
    assert main(["export", str(resumed), ALL]) == 0  # tracked live from its first step: it holds every row
    assert "nothing to send" in capsys.readouterr().out and sorted(resumed.rglob("*")) == live

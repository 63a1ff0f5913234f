"""The prepared GPU smoke test: does the CUDA path train, resume exactly and stay free of host syncs?

    python benchmarks/gpu_smoke.py --out gpu_smoke.json        # under 5 minutes on one GPU
    python benchmarks/gpu_smoke.py --device cpu --steps 30 --algos darc --no-timings   # dry run of the logic

On the device (default cuda), into fresh directories below --root:
  runs         every registered algorithm for --steps env steps (300) with a checkpoint every third of them;
               10-step episodes on 2DNav-v1, so CMAES and CEPG complete whole generations and get gradient steps
  resume       DARC + RDR, SAC, TEEN, SER-DA (K-means refit within the run), CEPG, CCEP: stopped right after the
               second checkpoint, rerun, and eval.csv and train.csv compared with the uninterrupted run bit for
               bit (timing columns aside)
  repeat       the DARC config again in a fresh directory: the same files
  cross_device the stopped DARC run continued with device=cpu is refused (CPU and CUDA streams differ); its
               CUDA checkpoint.pt and a completed run's agent.pt load on the CPU with rdr.setup.loading.load_agent
  host_syncs   synchronising CUDA calls (torch.cuda.set_sync_debug_mode) in buffer.add, update() and act() of
               every algorithm, after warm-up (counted as null in a CPU dry run)
  timings      benchmarks/gpu_check.py: update times at N = 1 and N = 25, peak memory
Writes one JSON report (--out) and prints it; exits 1 if any check failed. Without CUDA it says so, exits 0.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
import tempfile
import time
import traceback
import warnings
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

RESUMED = ("darc", "sac", "teen", "serda", "cepg", "ccep")
TIMING = {"wall_time_s", "env_steps_per_s"}
NO_CUDA = "no CUDA device: nothing to check (this smoke test needs a GPU); run it on a GPU node"


class _Stop(BaseException):
    """Raised right after a checkpoint, to stop a run there the way a killed job stops."""


def overrides(name: str, device: str, steps: int, small: bool) -> list[str]:
    from rdr.algos import REGISTRY

    third = max(1, steps // 3)
    out = [f"algo={name}", "env=nav2d_v1", "env.max_episode_steps=10", "budget=smoke", f"budget.total_steps={steps}",
           f"budget.start_steps={third}", f"budget.eval_every={third}", f"budget.final_window={third}",
           f"budget.checkpoint_every={third}", "budget.eval_episodes=2", "budget.log_every=10", f"device={device}",
           "progress=false", "keep_checkpoint=true"]
    if REGISTRY[name].config_class().default_actors == 1:
        out.append("beta=0")
    if name == "serda":  # a K-means fit and JS estimates inside the run
        out += [f"algo.refit_every={third}", "algo.js_every=20", "algo.kmeans_iters=10"]
    if small:
        out += ["algo.hidden=[8]", "algo.batch_size=8"]
    return out


def compose(args: list[str]):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(str(Path(__file__).resolve().parents[1] / "conf"), version_base="1.3"):
        return hydra_compose("config", overrides=args)


def rows(path: Path) -> list[dict[str, str]]:
    """A CSV's rows without the timing columns, as written (text compared, so bit for bit)."""
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


def same_logs(a: Path, b: Path) -> dict:
    out = {name: rows(a / name) == rows(b / name) for name in ("eval.csv", "train.csv") if (a / name).exists()}
    return {"equal": bool(out) and all(out.values()), **out}


def train(cfg, directory: Path, stop_at: int | None = None) -> dict:
    """Run (or resume) into `directory`; with stop_at, stop right after the checkpoint at that step."""
    import rdr.loop.train
    import rdr.run.lifecycle

    original = rdr.loop.train.Trainer.save_checkpoint

    def save_then_stop(self) -> None:
        original(self)
        if self.progress.step == stop_at:
            raise _Stop

    rdr.loop.train.Trainer.save_checkpoint = save_then_stop
    try:
        rdr.run.lifecycle.run(cfg, directory)
    except _Stop:
        pass
    finally:
        rdr.loop.train.Trainer.save_checkpoint = original
    return json.loads((directory / "result.json").read_text())


def check(report: dict, name: str, fn: Callable[[], dict]) -> None:
    """Run one section; a failure is recorded with its traceback and the others still run."""
    t = time.perf_counter()
    try:
        report[name] = fn()
    except Exception as err:
        report[name] = {"ok": False, "error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()}
    report[name]["seconds"] = round(time.perf_counter() - t, 2)
    print(f"{name}: ok={report[name].get('ok')} ({report[name]['seconds']} s)", file=sys.stderr, flush=True)


def section_runs(algos: list[str], make, root: Path) -> dict:
    out = {}
    for name in algos:
        try:
            result = train(make(name), root / "runs" / name)
            out[name] = {k: result[k] for k in ("status", "steps", "final_return", "device", "env_steps_per_s")}
        except Exception as err:
            out[name] = {"status": "error", "error": f"{type(err).__name__}: {err}"}
    return {"ok": all(r["status"] == "completed" for r in out.values()), "algos": out}


def section_resume(algos: list[str], make, root: Path, stop_at: int) -> dict:
    out = {}
    for name in algos:
        cut = root / "resume" / name
        first = train(make(name), cut, stop_at=stop_at)
        shutil.copytree(cut, root / "stopped" / name)  # a CUDA checkpoint for cross_device
        train(make(name), cut)
        out[name] = {"stopped_at": first["steps"] or stop_at, **same_logs(root / "runs" / name, cut)}
    return {"ok": all(r["equal"] for r in out.values()), "algos": out}


def section_repeat(make, root: Path) -> dict:
    train(make("darc"), root / "repeat" / "darc")
    result = same_logs(root / "runs" / "darc", root / "repeat" / "darc")
    return {"ok": result["equal"], **result}


def section_cross_device(make_on, device: torch.device, root: Path) -> dict:
    from rdr.config.identity import RunDirectoryConflict
    from rdr.setup.build import make_run_env
    from rdr.setup.loading import load_agent

    out: dict = {}
    stopped = root / "stopped" / "darc"
    if device.type == "cuda":
        try:
            train(make_on("darc", "cpu"), stopped)
            out["cpu_resume"] = "NOT refused"
        except RunDirectoryConflict as err:
            out["cpu_resume"] = f"refused: {err}"
    for label, path in (("checkpoint_on_cpu", stopped), ("agent_pt_on_cpu", root / "runs" / "darc")):
        cfg, agent = load_agent(path, "cpu")
        obs, _ = make_run_env(cfg, cfg.seed).reset(seed=cfg.seed)
        out[label] = {"action": agent.eval_act(obs).tolist(),
                      "on_cpu": all(t.device.type == "cpu" for t in tensors(agent.state_dict()))}
    ok = out.get("cpu_resume", "refused").startswith("refused") and all(
        out[k]["on_cpu"] for k in ("checkpoint_on_cpu", "agent_pt_on_cpu"))
    return {"ok": ok, **out}


def tensors(state: object):
    """Every tensor in a nested state dict."""
    if torch.is_tensor(state):
        yield state
    elif isinstance(state, dict):
        for value in state.values():
            yield from tensors(value)
    elif isinstance(state, (list, tuple)):
        for value in state:
            yield from tensors(value)


def count_syncs(fn: Callable[[], object], times: int) -> int | None:
    """Synchronising CUDA calls in `times` calls of fn (warnings of torch's sync debug mode); None on the CPU
    (the dry run calls fn all the same)."""
    if not torch.cuda.is_initialized():
        for _ in range(times):
            fn()
        return None
    torch.cuda.synchronize()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            for _ in range(times):
                fn()
        finally:
            torch.cuda.set_sync_debug_mode("default")
    return sum("synchroniz" in str(w.message) for w in caught)


def host_syncs(name: str, device: torch.device, small: bool) -> dict:
    """Syncs of one algorithm's buffer.add, update() and act(), on a 10k buffer after warm-up updates."""
    from rdr.algos import REGISTRY, EnvSpec
    from rdr.storage.buffer import ReplayBuffer

    obs_dim, act_dim, rng = 17, 6, np.random.default_rng(0)
    cls = REGISTRY[name]
    config = cls.config_class(name=name)
    if name == "serda":
        config.refit_every = 500  # a fit during the warm-up, then none in the counted updates
    if small:
        config.hidden, config.batch_size = [8], 8
    n = config.default_actors
    agent = cls(EnvSpec(obs_dim, act_dim, np.ones(act_dim, np.float32)), config, n, 0.0 if n == 1 else 0.001,
                device, 0)
    buf = ReplayBuffer(obs_dim, act_dim, 10_000, device)
    obs = rng.normal(size=obs_dim).astype(np.float32)

    def add() -> None:
        buf.add(obs, rng.uniform(-1, 1, act_dim), 0.5, obs, False)

    for _ in range(1000):
        add()
    for _ in range(5):  # lazy set-up (SER-DA's first fit, CEPG's first generation) is not per-step cost
        agent.update(buf)
    return {"buffer_add_x20": count_syncs(add, 20), "update_x5": count_syncs(lambda: agent.update(buf), 5),
            "act_x5": count_syncs(lambda: agent.act(obs, explore=True), 5)}


def section_host_syncs(algos: list[str], device: torch.device, small: bool) -> dict:
    out = {name: host_syncs(name, device, small) for name in algos}
    return {"ok": all(r["buffer_add_x20"] in (0, None) for r in out.values()), "algos": out,
            "note": "act() copies the action to the host for the env (>= 1 sync per call is expected)"}


def section_timings(root: Path) -> dict:
    from benchmarks import gpu_check

    path = root / "gpu_check.json"
    gpu_check.main(["--out", str(path)])
    report = json.loads(path.read_text())
    return {"ok": not any("error" in r for r in report["results"].values()), **report}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda", help="cuda (or cuda:N); cpu only to dry-run this script's logic")
    p.add_argument("--steps", type=int, default=300, help="env steps per run; a checkpoint every third")
    p.add_argument("--algos", nargs="*", default=None, help="default: every registered algorithm")
    p.add_argument("--no-timings", action="store_true", help="skip benchmarks/gpu_check.py")
    p.add_argument("--root", type=Path, default=None, help="where the runs go (default: a fresh temp directory)")
    p.add_argument("--out", type=Path, default=Path("gpu_smoke.json"))
    args = p.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(json.dumps({"cuda": False, "message": NO_CUDA}))
        return 0
    import rdr.commands.hydra_config
    from rdr.algos import REGISTRY

    rdr.commands.hydra_config.register()
    algos = args.algos or list(REGISTRY)
    root = args.root or Path(tempfile.mkdtemp(prefix="rdr-gpu-smoke-"))
    cuda, small = device.type == "cuda", device.type != "cuda"  # small nets keep the CPU dry run quick

    def make_on(name: str, on: str):
        return compose(overrides(name, on, args.steps, small))

    def make(name: str):
        return make_on(name, args.device)

    report: dict = {"cuda": cuda, "device": torch.cuda.get_device_name(device) if cuda else "cpu (dry run)",
                    "torch": torch.__version__, "cuda_version": torch.version.cuda, "root": str(root),
                    "steps": args.steps}
    started = time.perf_counter()
    check(report, "runs", lambda: section_runs(algos, make, root))
    resumed = [a for a in RESUMED if a in algos]
    check(report, "resume", lambda: section_resume(resumed, make, root, stop_at=2 * max(1, args.steps // 3)))
    if "darc" in algos:
        check(report, "repeat", lambda: section_repeat(make, root))
        check(report, "cross_device", lambda: section_cross_device(make_on, device, root))
    check(report, "host_syncs", lambda: section_host_syncs(algos, device, small))
    if cuda:
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()
    if cuda and not args.no_timings:
        check(report, "timings", lambda: section_timings(root))
    report["seconds"] = round(time.perf_counter() - started, 1)
    report["ok"] = all(v.get("ok") for v in report.values() if isinstance(v, dict))
    text = json.dumps(report, indent=1, default=str)
    print(text)
    args.out.write_text(text + "\n")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())

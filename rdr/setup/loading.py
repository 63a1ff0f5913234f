"""A finished (or interrupted) run, back as objects: its typed Config, its task's env and its trained agent.

The config comes from result.json's "config" (the whole resolved config, as training stored it); the
agent's weights from agent.pt (written when a run completes) or, for an unfinished run, from the
"agent" entry of checkpoint.pt (after checking its content hash). agent.pt is checked against the digest the
completed run's result.json holds (a record older than digests: loaded with a warning), and both are read with
torch.load(weights_only=True) (rdr/storage/safeload.py).
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from rdr.algos import Agent, agent_class
from rdr.config.schema import Config, actor_count
from rdr.setup.build import env_spec, make_agent, make_run_env
from rdr.storage import checkpoint, digests
from rdr.storage.records import AGENT, CHECKPOINT, RESULT, read_json
from rdr.storage.safeload import load_tensors


def load_config(run_dir: str | Path) -> Config:
    """The run's Config, typed as at training time (the algo node is its algorithm's schema class)."""
    path = Path(run_dir) / RESULT
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: {run_dir} is not a run directory")
    stored = read_json(path)["config"]
    try:
        algo = OmegaConf.merge(OmegaConf.structured(agent_class(stored["algo"]["name"]).config_class),
                               stored["algo"])
        cfg = OmegaConf.merge(OmegaConf.structured(Config), {k: v for k, v in stored.items() if k != "algo"})
        cfg.algo = algo
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as err:
        raise ValueError(f"{path}: the stored config does not fit this code's schema: {err}") from None


def agent_file(run_dir: str | Path) -> Path:
    """agent.pt if the run completed (never an older checkpoint in its place), else its checkpoint.pt."""
    run_dir = Path(run_dir)
    if read_json(run_dir / RESULT).get("status") == "completed":
        return run_dir / AGENT  # checked against the record before it is loaded
    for name in (AGENT, CHECKPOINT):
        if (run_dir / name).is_file():
            return run_dir / name
    raise FileNotFoundError(f"{run_dir} holds neither {AGENT} (written when a run completes) nor {CHECKPOINT} "
                            "(written during training): there is no trained agent to load")


def load_agent(run_dir: str | Path, device: str | torch.device = "cpu") -> tuple[Config, Agent]:
    """The run's Config and its agent with the saved weights, on `device`."""
    cfg = load_config(run_dir)
    device = torch.device(device)
    env = make_run_env(cfg, cfg.seed)
    try:
        spec = env_spec(env)
    finally:
        env.close()
    n_actors = actor_count(cfg.n_actors, cfg.algo.default_actors)
    agent = make_agent(cfg, spec, n_actors, device)
    path = agent_file(run_dir)
    if path.name == CHECKPOINT:
        state = checkpoint.read_agent(path, device)
    else:
        unverified = digests.check_vouched(path)
        if unverified:
            print(f"warning: {unverified}", file=sys.stderr)
        state = load_tensors(path, path, device)
    try:
        agent.load_state_dict(state)
    except (RuntimeError, KeyError, TypeError) as err:  # other shapes or entries than this code's agent
        lines = str(err).strip().splitlines()
        raise ValueError(f"{path} does not fit the agent this code builds from {Path(run_dir) / RESULT} "
                         f"({type(err).__name__}: {' '.join(lines[:2])[:300]}): load it with the code that wrote it "
                         "(result.json's git_commit)") from None
    return cfg, agent

"""SER-DA (Xu, Chen, Wen, Fu, Wang, IEEE TNNLS 2025): two-stage selective experience replay over a paired
double-actor method. No code or full text is public: this is the project's reconstruction from the abstract,
with every parameter unverified (docs/algorithms-double-actor.md, "SER-DA").

Composition: SER-DA holds a base agent (DARC by default; GD3 or TDDR) and changes one thing, which
minibatch each pair trains on. Stage i (pair i: actor i and critic i) draws its minibatch with
rdr.algos.selective.SelectiveSampler for actor i; the base method's target, losses, acting and RDR term are the
base's own code. The base's batched step runs both stages at once, each on its own selected minibatch.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf
from torch import Tensor

from rdr.algos.base import ActorCritic, Agent, Diagnostics
from rdr.algos.darc import DARC
from rdr.algos.gd3 import GD3
from rdr.algos.selective import SelectiveSampler, SelectiveSettings
from rdr.algos.tddr import TDDR
from rdr.config.schema import AlgoConfig, Check, one_of
from rdr.storage.buffer import Batch, ReplayBuffer

BASES: dict[str, type[ActorCritic]] = {"darc": DARC, "gd3": GD3, "tddr": TDDR}


@dataclass
class SERDAConfig(SelectiveSettings, AlgoConfig):
    default_actors: int = 2
    policy_freq: int = 1  # every base updates each pair once per env step
    base: str = "darc"  # darc | gd3 | tddr; unknown for the RDR paper's SER-DA baseline
    base_params: dict[str, Any] = field(default_factory=dict)  # the base's own values, e.g. {nu: 0.1}
    # Each base's per-task values, {base: {key: value}}, composed by conf/algo/serda.yaml from the files that
    # configure that base alone (conf/algo_env/<base>_<env>.yaml), so SER-DA over DARC on Hopper has DARC's
    # nu there. base_params, the user's, win over them.
    base_task_params: dict[str, dict[str, Any]] = field(default_factory=dict)

    def checks(self, n_actors: int) -> dict[str, Check]:
        """SER-DA's keys, and the values set for its base (in base_params, else in base_task_params.<base>),
        checked by the base's own hook."""
        checks = {**super().checks(n_actors), **self.selective_checks(), "base": one_of(self.base, BASES)}
        if self.base not in BASES:
            return checks
        try:
            base = base_config(self)
        except ValueError as err:
            return {**checks, "base_params": Check(False, str(err))}
        task = self.base_task_params.get(self.base, {})
        for key, check in base.checks(n_actors).items():  # the other keys are SER-DA's own, or the base's defaults
            if key in self.base_params:
                checks[f"base_params.{key}"] = check
            elif key in task:
                checks[f"base_task_params.{self.base}.{key}"] = check
        return checks


def base_config(cfg: SERDAConfig) -> AlgoConfig:
    """The base method's config: its schema, SER-DA's shared values, the base's per-task values
    (`base_task_params[base]`), then `base_params` (type-checked)."""
    schema = BASES[cfg.base].config_class
    shared = {f.name: getattr(cfg, f.name) for f in fields(AlgoConfig)}
    task = cfg.base_task_params.get(cfg.base, {})
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), {**shared, "name": cfg.base}, task, cfg.base_params)
    except Exception as err:
        first = str(err).splitlines()[0]  # OmegaConf's further lines repeat the key and the schema
        raise ValueError(f"must fit algo.base={cfg.base}'s config (over algo.base_task_params.{cfg.base}): "
                         f"{first}") from None
    return OmegaConf.to_object(merged)


class SelectiveReplay:
    """What the base's update sees in place of the buffer: `sample` draws minibatch i for actor i."""

    def __init__(self, buffer: ReplayBuffer, sampler: SelectiveSampler) -> None:
        self.buffer, self.sampler = buffer, sampler

    def sample(self, k: int, batch_size: int) -> Batch:
        return self.buffer.gather(self.sampler.sample(self.buffer, k, batch_size))


class SERDA(Agent):
    name = "serda"
    config_class = SERDAConfig
    min_actors = 2
    max_actors = None

    def setup(self) -> None:
        self.base = BASES[self.cfg.base](self.spec, base_config(self.cfg), self.n_actors, self.beta, self.device,
                                         self.seed)
        self.sampler = SelectiveSampler(self.cfg, self.n_actors, self.max_action, self.device)

    def behaviour(self, obs: Tensor) -> Tensor:
        """Every actor's behaviour policy mu_i(s) + N(0, (expl_noise A_max)^2), clipped: [N, B, A]."""
        with torch.no_grad():
            actions, _ = self.base.actors(obs)
            noise = torch.randn_like(actions) * (self.cfg.expl_noise * self.max_action)
            return self.base.clip_action(actions + noise)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        return self.base.act(obs, explore)

    @property
    def diagnostics(self) -> Diagnostics:
        return self.base.diagnostics  # the base's actors and critics are the only ones

    def update(self, buffer: ReplayBuffer) -> dict[str, Tensor]:
        self.sampler.observe(buffer, self.behaviour)
        return self.base.update(SelectiveReplay(buffer, self.sampler))

    def state_dict(self) -> dict:
        # Flat, so the loop's finiteness check still sees the base's networks.
        return {**self.base.state_dict(), "sampler": self.sampler.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.base.load_state_dict(state)
        self.sampler.load_state_dict(state["sampler"])

"""DARC (Lyu et al., AAAI 2022, dmksjfl/DARC @ 112ddf7): double actors with regularised critics.

Pair i = actor i + critic i on minibatch i, every pair updated once per env step. The target mixes the
actors' clipped double-Q values, nu * min + (1 - nu) * max; critic i is pulled towards the others by
lambda * MSE. N actors: min over all target critics per actor, then the nu-mix over all actors.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from rdr.algos.base import ActorCritic
from rdr.config.schema import AlgoConfig, Check, at_least, within
from rdr.learning.nets import off_diagonal
from rdr.storage.buffer import Batch


@dataclass
class DARCConfig(AlgoConfig):
    default_actors: int = 2
    policy_freq: int = 1  # the reference parses --policy-freq and ignores it: every pair, every env step
    nu: float = 0.1  # q_weight: weight of the min over actors in the soft mix
    reg: float = 0.005  # lambda: weight of the cross-critic regulariser

    def checks(self, n_actors: int) -> dict[str, Check]:
        return {**super().checks(n_actors), "nu": within(self.nu, 0, 1), "reg": at_least(self.reg, 0)}


class DARC(ActorCritic):
    name = "darc"
    config_class = DARCConfig
    min_actors = 2
    max_actors = None
    paired = True

    def combine(self, values: Tensor, batch: Batch) -> Tensor:
        nu = self.cfg.nu
        return nu * values.min(dim=0).values + (1.0 - nu) * values.max(dim=0).values

    def critic_loss(self, batch: Batch, y: Tensor) -> Tensor:
        q = self.critics(batch.obs, batch.act)  # [N, B]: critic i on minibatch i, the only values with gradients
        td = ((q - y) ** 2).mean(dim=-1)
        # lambda * mean over j != i of MSE(Q_i, stopgrad(Q_j)) on minibatch i; for N = 2 the reference term.
        with torch.no_grad():
            others = off_diagonal(self.n_critics, self.critics, batch.obs, batch.act)  # Q_{i+s} on minibatch i
        reg = sum(((q - q_other) ** 2).mean(dim=-1) for q_other in others) / (self.n_critics - 1)
        return (td + self.cfg.reg * reg).sum()

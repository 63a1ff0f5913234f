"""TDDR (Chen, Chen, Liu, Fang, Neural Networks 2025, arXiv 2409.19231; C-suu/TDDR @ 7ab6a18).

Pairs as in DARC (actor i + critic i on minibatch i, each pair once per env step). The target picks, per
sample, the target actor whose candidate bootstrap has the smaller absolute TD error against the target
critics' clipped value of the replayed pair:
    delta_j = r + gamma (1 - d) V_j - min_m Q'_m(s, a),   y = r + gamma (1 - d) V_{argmin_j |delta_j|}
with V_j the clipped double-Q value of target actor j (shared noise). Ties go to the lowest index (actor 1),
as `<=` in the reference; for N actors the argmin runs over all of them. There is no extra loss term.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from rdr.algos.base import ActorCritic
from rdr.config.schema import AlgoConfig
from rdr.storage.buffer import Batch


@dataclass
class TDDRConfig(AlgoConfig):
    default_actors: int = 2
    # main.py passes policy_freq=2, which TDDR.__init__ does not accept; the class applies no delay.
    policy_freq: int = 1


class TDDR(ActorCritic):
    name = "tddr"
    config_class = TDDRConfig
    min_actors = 2
    max_actors = None
    paired = True

    def replayed_value(self, batch: Batch) -> Tensor:
        """min over the target critics at the replayed (s, a) of each minibatch: [K, B]."""
        k, b = batch.rew.shape
        q = self.critic_target(batch.obs.reshape(k * b, -1), batch.act.reshape(k * b, -1))
        return q.min(dim=0).values.reshape(k, b)

    def combine(self, values: Tensor, batch: Batch) -> Tensor:
        discount = self.cfg.gamma * batch.not_done
        delta = batch.rew + discount * values - self.replayed_value(batch)  # [N, K, B]
        choice = delta.abs().argmin(dim=0, keepdim=True)  # argmin returns the first minimum: ties to actor 1
        return values.gather(0, choice).squeeze(0)

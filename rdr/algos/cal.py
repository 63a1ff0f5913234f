"""CAL = SDQ-CAL (Li, Zhou, Lu, Li, arXiv 2205.03819; LQNew/SDQ-CAL @ f24301c): simultaneous double
Q-learning with conservative advantage learning.

No target actors. Every critic trains on ONE shared minibatch per env step with its own crossed target,
and all actors step together (policy_freq 1). For pair i and its partner critic p(i) = (i + 1) mod N
(for N = 2 exactly the reference's swap):
    r~_i = beta_CAL (min(Q'_i, Q'_p(i))(s, a) - Q'_i(s, clip(mu_i(s) + eps)))    current actors, at s
    y_i  = r + r~_i + gamma (1 - d) Q'_p(i)(s', clip(mu_i(s') + eps'))            r~ is not masked by d
with eps, eps' one clipped-noise draw each, shared by all actors. Acting scores each actor's action by the
sum of all critics; ties go to the highest index (the reference's strict > picks actor 2 on a tie).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from rdr.algos.base import ActorCritic
from rdr.config.schema import AlgoConfig, Check, within
from rdr.learning.nets import EnsembleLinear
from rdr.storage.buffer import Batch


@dataclass
class CALConfig(AlgoConfig):
    default_actors: int = 2
    policy_freq: int = 1  # SDQ_CAL's value: actors and critic targets every iteration
    cal_beta: float = 0.019  # beta_CAL, the advantage-learning weight (named apart from RDR's beta)
    pure_al: bool = False  # the reference's pure_al: Q'_i(s, a) replaces the min in r~
    orthogonal_init: bool = False  # the reference's weight_init: orthogonal weights, zero biases

    def checks(self, n_actors: int) -> dict[str, Check]:
        return {**super().checks(n_actors), "cal_beta": within(self.cal_beta, 0, 1)}  # an advantage-learning weight


@dataclass
class CALReferenceConfig(CALConfig):
    """The reference's own values (spec 7, `cal_reference_defaults`); its 25e3 random steps are a budget
    setting: budget.start_steps=25000."""

    gamma: float = 0.98
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    orthogonal_init: bool = True


def orthogonal_init_(module: nn.Module) -> None:
    """Orthogonal weights per member and zero biases on every ensemble layer, as weight_init per Linear."""
    with torch.no_grad():
        for layer in module.modules():
            if isinstance(layer, EnsembleLinear):
                for weight in layer.weight:  # [in, out]: the transpose of an orthogonal draw is one
                    nn.init.orthogonal_(weight)
                layer.bias.zero_()


class CAL(ActorCritic):
    name = "cal"
    config_class = CALConfig
    min_actors = 2
    max_actors = None
    paired = True  # one critic per actor
    uses_actor_target = False

    def setup(self) -> None:
        # One minibatch shared by every critic and actor (actor i still scored by critic i).
        self.n_batches = 1
        self.actor_batch = torch.zeros(self.n_actors, dtype=torch.long, device=self.device)
        if self.cfg.orthogonal_init:
            orthogonal_init_(self.actors)
            orthogonal_init_(self.critics)
            self.critic_target.load_state_dict(self.critics.state_dict())

    def select(self, obs: Tensor, actions: Tensor) -> Tensor:
        # scores[j] = sum over critics m of Q_m(s, a_j); the last maximum wins, as `>` does for two actors.
        scores = self.critics(obs.expand(self.n_actors, -1), actions).sum(dim=0)
        return actions[self.n_actors - 1 - scores.flip(0).argmax()]

    @staticmethod
    def partner(x: Tensor) -> Tensor:
        """Row i of the result is row p(i) = (i + 1) mod N of x."""
        return x.roll(-1, dims=0)

    def cross_target(self, obs: Tensor, actions: Tensor) -> Tensor:
        """Q'_p(i)(obs, actions[i]) for every i: [N, B]. Critic m gets actions[m - 1]; rows then shift."""
        return self.partner(self.critic_target(obs.expand(self.n_actors, -1, -1), actions.roll(1, dims=0)))

    def critic_targets(self, batch: Batch) -> Tensor:
        """y_i for every critic on the shared minibatch: [N, B]."""
        c = self.cfg
        obs, act, next_obs = batch.obs[0], batch.act[0], batch.next_obs[0]
        current, _ = self.actors(obs)  # [N, B, A]
        smoothed = self.clip_action(current + self.smoothing_noise(current[0]))
        own = self.critic_target(obs.expand(self.n_actors, -1, -1), smoothed)  # Q'_i(s, clip(mu_i(s) + eps))
        replayed = self.critic_target(obs, act)  # Q'_m(s, a): [N, B]
        baseline = replayed if c.pure_al else torch.min(replayed, self.partner(replayed))
        advantage = c.cal_beta * (baseline - own)
        following, _ = self.actors(next_obs)  # online actors: SDQ-CAL has no target actors
        following = self.clip_action(following + self.smoothing_noise(following[0]))
        bootstrap = self.cross_target(next_obs, following)
        return batch.rew + advantage + c.gamma * batch.not_done * bootstrap

    def critic_loss(self, batch: Batch, y: Tensor) -> Tensor:
        q = self.critics(batch.obs[0], batch.act[0])  # every critic on the shared minibatch: [N, B]
        return ((q - y) ** 2).mean(dim=-1).sum()


class CALReference(CAL):
    name = "cal_reference"
    config_class = CALReferenceConfig

"""SAC v2 (Haarnoja et al. 2018, arXiv 1812.05905): twin Q, no V network, automatic temperature.

Single-actor reference. Differs from the TD3 base in: a stochastic actor and no actor target, the
entropy term in the target and the actor loss, a temperature update, and targets updated every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from rdr.algos.base import ActorCritic
from rdr.config.schema import AlgoConfig, Check, positive
from rdr.learning.nets import GaussianActorEnsemble, adam
from rdr.storage.buffer import Batch


@dataclass
class SACConfig(AlgoConfig):
    actor_lr: float = 3e-4  # the SAC standard (see docs/fidelity.md)
    critic_lr: float = 3e-4
    policy_freq: int = 1
    alpha_lr: float = 3e-4
    init_alpha: float = 1.0
    autotune: bool = True
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    def checks(self, n_actors: int) -> dict[str, Check]:
        log_std = Check(self.log_std_max > self.log_std_min, f"must be above algo.log_std_min={self.log_std_min}")
        return {**super().checks(n_actors), "alpha_lr": positive(self.alpha_lr),
                "init_alpha": positive(self.init_alpha), "log_std_max": log_std}  # log_std_min: its pair


class SAC(ActorCritic):
    name = "sac"
    compilable = False  # its actor step (with the temperature) is its own, not the shared objective
    config_class = SACConfig
    uses_actor_target = False

    def setup(self) -> None:
        self.log_alpha = torch.tensor(float(np.log(self.cfg.init_alpha)), device=self.device, requires_grad=True)
        self.alpha_opt = adam([self.log_alpha], self.cfg.alpha_lr)
        # -dim(A) for log pi measured in the squashed space [-1, 1]^A (GaussianActorEnsemble.sample), so the
        # target does not depend on the task's action bound (docs/fidelity.md, "SAC").
        self.target_entropy = -float(self.spec.act_dim)

    def build_actors(self) -> nn.Module:
        c = self.cfg
        return GaussianActorEnsemble(self.n_actors, self.spec.obs_dim, self.spec.act_dim, c.hidden,
                                     self.max_action, c.log_std_min, c.log_std_max)

    @property
    def alpha(self) -> Tensor:
        return self.log_alpha.detach().exp()

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        with torch.no_grad():
            obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
            action = self.actors.sample(obs_t)[0] if explore else self.actors(obs_t)[0]
        return action[0, 0].cpu().numpy()

    def next_values(self, batch: Batch) -> Tensor:
        """min over target critics minus alpha * log pi, at a' ~ pi(.|s') of the current policy."""
        next_obs = batch.next_obs[0]
        action, log_prob = self.actors.sample(next_obs)  # [1, B, A], [1, B]
        q = self.critic_target(next_obs, action[0]).min(dim=0).values
        return (q - self.alpha * log_prob[0]).reshape(1, 1, -1)

    def update_actors(self, batch: Batch) -> dict[str, Tensor]:
        obs = batch.obs[0]
        action, log_prob = self.actors.sample(obs)
        q = self.critics(obs, action[0]).min(dim=0).values
        loss = (self.alpha * log_prob[0] - q).mean()
        grads = torch.autograd.grad(loss, self.actor_params)
        for p, g in zip(self.actor_params, grads):
            p.grad = g
        self.actor_opt.step()
        logs = {"actor_loss": loss.detach(), "alpha": self.alpha}
        if self.cfg.autotune:
            # The paper's objective J(alpha) = E[-alpha (log pi + H_target)], with alpha = exp(log_alpha).
            alpha_loss = -(self.log_alpha.exp() * (log_prob.detach() + self.target_entropy)).mean()
            self.alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_opt.step()
            logs["alpha_loss"] = alpha_loss.detach()
        return logs

    def modules(self) -> dict:
        return {**super().modules(), "alpha_opt": self.alpha_opt}

    def state_dict(self) -> dict:
        return {**super().state_dict(), "log_alpha": self.log_alpha.detach().clone()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])

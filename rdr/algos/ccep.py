"""CCEP (Li, Gong, He, Hou, Liu, AAMAS 2023, arXiv 2301.02375; Jincate/CCEP @ 9a1d059).

One centralized actor on concat(state, one-hot context); seen from outside it is N actors, one per
context, so the base class's acting, RDR and diversity code apply unchanged. What CCEP changes:

- acting: the context is drawn uniformly at every env step; evaluation uses context 0 (pessimistic);
- one twin critic whose second head is negated everywhere, Q2 = -head2 (the reference's way of making
  the two value functions start from different, mirrored estimates);
- the target uses the target actor under the next step's context c' (uniform; see `next_contexts`);
- the actor loss is the mean over contexts of each context's exploration style (`STYLES`), and RDR's
  term is averaged alike: context k contributes (1/N)(L_o,k + beta L_k).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from rdr.algos.base import ActorCritic
from rdr.config.schema import AlgoConfig, Check, one_of
from rdr.learning.nets import ActorEnsemble, CriticEnsemble
from rdr.storage.buffer import Batch

EVAL_RULES = ("context0", "argmax_q")


@dataclass
class CCEPConfig(AlgoConfig):
    default_actors: int = 5  # the RDR paper's CCEP has 5 actors: contexts 0..4, one style each
    # context0: the reference's evaluation (the pessimistic style); argmax_q: at each state the context whose
    # action has the highest min(Q1, Q2), the double-actor methods' rule under CCEP's own twin critic.
    eval_rule: str = "context0"
    # false: the partners' phi_k are stop-gradded (every method's RDR term); true: the literal gradient of
    # sum_k L_k, which on CCEP's one shared network is exactly twice as strong (docs/fidelity.md).
    partner_gradient: bool = False

    def checks(self, n_actors: int) -> dict[str, Check]:
        return {**super().checks(n_actors), "eval_rule": one_of(self.eval_rule, EVAL_RULES)}


# Exploration styles, the value context k maximises from the twin estimates (q1, q2): context k takes
# style k mod 5. The reference has the first four for its 4 contexts; the fifth (the mean, between the
# pessimistic and optimistic styles) is the spec's recommendation for the RDR paper's 5 actors.
STYLES = ("min", "max", "q1", "q2", "mean")


def style_values(q1: Tensor, q2: Tensor) -> Tensor:
    """Every style's value from the two critic estimates: [len(STYLES), ...], in STYLES order."""
    return torch.stack([torch.min(q1, q2), torch.max(q1, q2), q1, q2, 0.5 * (q1 + q2)])


class ContextActor(nn.Module):
    """One deterministic actor on concat(state, one-hot context), presented as N actors, one per context.

    forward returns actions [N, B, A] and phi [N, B, D], row k computed under context k, like an
    `ActorEnsemble`; phi_k is the actor's last hidden layer under context k."""

    def __init__(self, n_contexts: int, obs_dim: int, act_dim: int, hidden: Sequence[int],
                 max_action: Tensor) -> None:
        super().__init__()
        self.n = n_contexts
        self.net = ActorEnsemble(1, obs_dim + n_contexts, act_dim, hidden, max_action)

    def with_context(self, obs: Tensor, context: Tensor) -> tuple[Tensor, Tensor]:
        """Action [B, A] and phi [B, D] of state b under context[b] (integer labels)."""
        actions, phi = self.net(torch.cat([obs, F.one_hot(context, self.n).to(obs.dtype)], dim=-1))
        return actions[0], phi[0]

    def contextual(self, obs: Tensor) -> Tensor:
        """The network's input [N * B, O + N] for obs [B, O] (the same states under every context) or [N, B, O]
        (row k under context k)."""
        obs = obs.expand(self.n, -1, -1) if obs.dim() == 2 else obs
        b = obs.shape[1]
        context = torch.arange(self.n, device=obs.device).repeat_interleave(b)
        return torch.cat([obs.reshape(self.n * b, -1), F.one_hot(context, self.n).to(obs.dtype)], dim=-1)

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """obs [B, O] (the same states under every context) or [N, B, O] (row k under context k)."""
        actions, phi = self.net(self.contextual(obs))
        return actions[0].reshape(self.n, -1, actions.shape[-1]), phi[0].reshape(self.n, -1, phi.shape[-1])

    def hidden(self, obs: Tensor) -> list[Tensor]:
        """Every hidden layer under each context: [N, B, H_l] per layer."""
        return [h[0].reshape(self.n, -1, h.shape[-1]) for h in self.net.hidden(self.contextual(obs))]


class CCEP(ActorCritic):
    name = "ccep"
    config_class = CCEPConfig
    min_actors = 2
    max_actors = None

    def setup(self) -> None:
        self.head_sign = torch.tensor([[1.0], [-1.0]], device=self.device)  # Q2 = -head2 (reference)
        self.context = 0

    def build_actors(self) -> nn.Module:
        return ContextActor(self.n_actors, self.spec.obs_dim, self.spec.act_dim, self.cfg.hidden,
                            self.max_action)

    def q_values(self, critics: CriticEnsemble, obs: Tensor, act: Tensor) -> Tensor:
        """(Q1, Q2) [2, B] with the second head negated, for the online or the target critic."""
        return critics(obs, act) * self.head_sign

    # ----- acting ---------------------------------------------------------------------------------------
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        # A fresh uniform context at every env step (reference main.py); evaluation: the min style.
        self.context = int(self.rng.integers(self.n_actors)) if explore else 0
        return super().act(obs, explore)

    def select(self, obs: Tensor, actions: Tensor) -> Tensor:
        return actions[self.context]

    def eval_act(self, obs: np.ndarray) -> np.ndarray:
        if self.cfg.eval_rule == "context0":
            return self.act(obs, explore=False)
        with torch.no_grad():
            obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
            actions, _ = self.actors(obs_t)
            best = self.actor_values(obs_t)[:, 0].argmax()  # the first maximum: ties go to context 0
        return actions[best, 0].cpu().numpy()

    def actor_values(self, obs: Tensor) -> Tensor:
        """min(Q1, Q2)(s, a_k): one yardstick for every context (each style's own value would favour the
        optimistic ones); the pessimistic value the reference evaluates with and bootstraps from."""
        actions, _ = self.actors(obs)
        n, b, a = actions.shape
        flat_obs = obs.expand(n, -1, -1).reshape(n * b, -1)
        return self.q_values(self.critics, flat_obs, actions.reshape(n * b, a)).min(dim=0).values.reshape(n, b)

    # ----- critic -------------------------------------------------------------------------------------------
    def next_contexts(self, batch_size: int) -> Tensor:
        """The contexts c' of the next states. The reference stores the c' it drew at acting time; that
        draw is uniform and independent of the transition, so a fresh uniform draw has its distribution."""
        return torch.randint(0, self.n_actors, (batch_size,), device=self.device)

    def next_values(self, batch: Batch) -> Tensor:
        next_obs = batch.next_obs[0]
        actions, _ = self.actor_target.with_context(next_obs, self.next_contexts(next_obs.shape[0]))
        actions = self.clip_action(actions + self.smoothing_noise(actions))
        q = self.q_values(self.critic_target, next_obs, actions)
        return q.min(dim=0).values.reshape(1, 1, -1)

    def critic_loss(self, batch: Batch, y: Tensor) -> Tensor:
        q = self.q_values(self.critics, batch.obs[0], batch.act[0])
        return ((q - y) ** 2).mean(dim=-1).sum()

    # ----- actor --------------------------------------------------------------------------------------------
    def policy_loss(self, obs: Tensor, actions: Tensor) -> Tensor:
        """Context k's share of -(1/N) sum_k mean style_{k mod 5}(Q1, Q2)(s, a_k): [N]."""
        n, b, _ = actions.shape
        q = self.q_values(self.critics, obs.reshape(n * b, -1), actions.reshape(n * b, -1)).reshape(2, n, b)
        contexts = torch.arange(n, device=q.device)
        own = style_values(q[0], q[1])[contexts % len(STYLES), contexts]  # [N, B]
        return -own.mean(dim=-1) / n

    @property
    def partner_gradient(self) -> bool:
        return self.cfg.partner_gradient

    @property
    def rdr_weight(self) -> float:
        """beta / N: each context's loss is (1/N)(L_o,k + beta L_k), the policy loss's 1/N (the reference's
        mean over styles) applied to the RDR term too, so beta weighs RDR against the policy loss as in
        every other method (docs/fidelity.md)."""
        return self.beta / self.n_actors

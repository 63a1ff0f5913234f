"""GD3 (Lyu, Yang, Yan, Li, arXiv 2112.11216; dmksjfl/GD3 @ 437fb89): generalized-activated double actors.

Pairs as in DARC (actor i + critic i on minibatch i, each pair once per env step), but the target of pair i
uses actor i's own target only: K noisy copies a'_k = clip(mu'_i(s') + clip(eps_k)), q_k = min over the
target critics, and the bootstrap value is the activation-weighted mean
    V = sum_k w_k q_k / sum_k w_k,  w_k = f(q_k - max_k q_k)
with f one of the reference code's activations. N actors: the min runs over all N target critics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from rdr.algos.base import ActorCritic
from rdr.config.schema import AlgoConfig, Check, one_of, positive
from rdr.storage.buffer import Batch

# When |sum_k w_k| is below this fraction of sum_k |w_k| (in particular 0/0: all q_k equal under poly or relu
# with bias 0), the weighted mean is undefined or pure rounding: use the plain mean instead.
WEIGHT_FLOOR = 1e-6


def _poly(x: Tensor, c: GD3Config) -> Tensor:
    # Grows as q falls below the max, whose weight is `bias`: the operator leans low, as coded.
    return (c.act_alpha * x).abs() ** c.act_beta + c.bias


def _exponential(x: Tensor, c: GD3Config) -> Tensor:
    return c.root ** (c.act_beta * x + c.bias)


def _relu(x: Tensor, c: GD3Config) -> Tensor:
    return c.act_beta * x + c.bias  # the reference's 'ReLu' has no clamp: weights <= 0 with bias 0


def _tanh(x: Tensor, c: GD3Config) -> Tensor:
    return 1.0 + torch.tanh(c.act_beta * x) + c.bias  # = 2 e^{bx} / (e^{bx} + e^{-bx}), without overflow


# f(x) for x = q - max_k q_k <= 0, as GD3.py's generalized_activation_opertator computes it.
ACTIVATIONS = {"poly": _poly, "exponential": _exponential, "relu": _relu, "tanh": _tanh}


@dataclass
class GD3Config(AlgoConfig):
    default_actors: int = 2
    policy_freq: int = 1  # the reference updates every pair on every env step, without delay
    activation: str = "poly"  # poly | exponential | relu | tanh (the reference's 'ReLu' is 'relu')
    act_beta: float = 2.0  # the activation's beta (named apart from RDR's beta); poly's exponent
    act_alpha: float = 0.05  # poly's scale, hard-coded as alpha_index in the reference
    root: float = math.e  # exponential's base; main.py passes e (SD3's softmax)
    bias: float = 0.0
    noise_samples: int = 50  # K
    importance_sampling: bool = False  # the reference's --imps, default off

    def checks(self, n_actors: int) -> dict[str, Check]:
        """act_beta, act_alpha and root > 0: the reference's values are; at act_beta <= 0 poly weighs the
        maximum infinitely or the operator leans the other way. bias: any finite number."""
        return {**super().checks(n_actors), "activation": one_of(self.activation, ACTIVATIONS),
                "act_beta": positive(self.act_beta), "act_alpha": positive(self.act_alpha),
                "root": positive(self.root), "noise_samples": positive(self.noise_samples)}


def activated_mean(q: Tensor, weights: Tensor, inverse_pdf: Tensor | None = None) -> Tensor:
    """sum_k w_k q_k / sum_k w_k over the last dim, optionally with each term divided by the noise pdf."""
    if inverse_pdf is not None:
        weights = weights * inverse_pdf
    total = weights.sum(dim=-1)
    degenerate = total.abs() <= WEIGHT_FLOOR * weights.abs().sum(dim=-1)
    value = (weights * q).sum(dim=-1) / torch.where(degenerate, torch.ones_like(total), total)
    return torch.where(degenerate, q.mean(dim=-1), value)


class GD3(ActorCritic):
    name = "gd3"
    config_class = GD3Config
    min_actors = 2
    max_actors = None
    paired = True

    def raw_noise(self, shape: tuple[int, ...]) -> Tensor:
        """Unclipped target-policy noise, independent per sample k; the pdf is taken before the clip."""
        return torch.randn(shape, device=self.device) * (self.cfg.policy_noise * self.max_action)

    def inverse_pdf(self, noise: Tensor) -> Tensor:
        """1 / prod_d N(noise_d; 0, sigma_d), up to a per-row constant that cancels in the weighted mean."""
        sigma = self.cfg.policy_noise * self.max_action
        exponent = (noise**2 / (2 * sigma**2)).sum(dim=-1)
        return torch.exp(exponent - exponent.max(dim=-1, keepdim=True).values)  # no overflow in float32

    def critic_targets(self, batch: Batch) -> Tensor:
        c = self.cfg
        n, b, a = self.n_batches, batch.rew.shape[-1], self.spec.act_dim
        own_action, _ = self.actor_target(batch.next_obs)  # member i on minibatch i: [N, B, A]
        noise = self.raw_noise((n, b, c.noise_samples, a))
        clip = c.noise_clip * self.max_action
        actions = self.clip_action(own_action.unsqueeze(2) + noise.clamp(-clip, clip))
        obs = batch.next_obs.unsqueeze(2).expand(-1, -1, c.noise_samples, -1)
        q = self.critic_target(obs.reshape(n * b * c.noise_samples, -1), actions.reshape(-1, a))
        q = q.min(dim=0).values.reshape(n, b, c.noise_samples)
        weights = ACTIVATIONS[c.activation](q - q.max(dim=-1, keepdim=True).values, c)
        value = activated_mean(q, weights, self.inverse_pdf(noise) if c.importance_sampling else None)
        return batch.rew + c.gamma * batch.not_done * value

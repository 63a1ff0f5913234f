"""Representation distinguishability regularisation (RDR, paper eq. 5) and actor-diversity metrics."""

from __future__ import annotations

import math

import torch
from torch import Tensor


def distinguishability(phi: Tensor, others: Tensor | None = None) -> Tensor:
    """L_i = sum_{k != i} mean_b <phi_i(s_b), stopgrad(phi_k(s_b))> for every actor i; returns [N].

    phi: [N, B, D], row i = actor i's representation on the states of actor i's own minibatch.
    others: [N, B, D], row i = sum over k != i of actor k's representation on actor i's minibatch, for
    methods that give each actor its own minibatch; None when all actors share one batch (then it is
    computed from phi). The stop-gradient gives actor i exactly the gradient the paper's sequential
    per-actor update gives it (d L_i / d phi_i = (1/B) sum_{k != i} phi_k); without it, summing L over i
    would double beta.
    """
    if others is None:
        detached = phi.detach()
        others = detached.sum(dim=0) - detached  # sum over k != i, in O(N) instead of O(N^2)
    return (phi * others.detach()).sum(dim=-1).mean(dim=-1)


def diversity_metrics(actions: Tensor, phi: Tensor) -> dict[str, float]:
    """Diagnostics of how different N actors are on one batch of states.

    actions [N, B, A], phi [N, B, D]. Pairwise metrics average over the N(N-1)/2 pairs and the batch;
    they are NaN for a single actor. dead_frac_i is the fraction of actor i's phi units that are zero on
    every state of the batch.
    """
    n = phi.shape[0]
    dead = (phi <= 0).all(dim=1).float().mean(dim=-1)  # [N]
    metrics = {"dead_frac": dead.mean().item()}
    metrics.update({f"dead_frac_{i}": dead[i].item() for i in range(n)})
    if n < 2:
        metrics.update(phi_inner=math.nan, phi_cosine=math.nan, action_distance=math.nan)
        return metrics
    pairs = torch.triu_indices(n, n, offset=1, device=phi.device)
    phi_i, phi_k = phi[pairs[0]], phi[pairs[1]]  # [P, B, D]
    inner = (phi_i * phi_k).sum(-1)
    cosine = inner / (phi_i.norm(dim=-1) * phi_k.norm(dim=-1)).clamp_min(1e-12)
    distance = (actions[pairs[0]] - actions[pairs[1]]).norm(dim=-1)
    metrics.update(
        phi_inner=inner.mean().item(), phi_cosine=cosine.mean().item(), action_distance=distance.mean().item()
    )
    return metrics

"""Representation distinguishability regularisation (RDR, paper eq. 5) and actor-diversity metrics."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor


def distinguishability(phi: Tensor, others: Tensor | None = None, partner_gradient: bool = False) -> Tensor:
    """L_i = sum_{k != i} mean_b <phi_i(s_b), stopgrad(phi_k(s_b))> for every actor i; returns [N].

    phi: [N, B, D], row i = actor i's representation on the states of actor i's own minibatch.
    others: [N, B, D], row i = sum over k != i of actor k's representation on actor i's minibatch, for
    methods that give each actor its own minibatch; None when all actors share one batch (then it is
    computed from phi). With independent actors the stop-gradient gives actor i exactly the gradient the
    paper's sequential per-actor update gives it (d L_i / d phi_i = (1/B) sum_{k != i} phi_k); without it,
    summing L over i would double beta. `partner_gradient` (one shared batch only) drops the stop-gradient:
    the literal gradient of sum_i L_i, which on weights that every phi_k depends on (CCEP's one network) is
    exactly twice the stop-gradient's (docs/fidelity.md, "CCEP's partner gradient").
    """
    if others is None:
        partners = phi if partner_gradient else phi.detach()
        others = partners.sum(dim=0) - partners  # sum over k != i, in O(N) instead of O(N^2)
    elif partner_gradient:
        raise ValueError("partner_gradient needs the partners' phi on one shared batch (others=None)")
    return (phi * (others if partner_gradient else others.detach())).sum(dim=-1).mean(dim=-1)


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


ACTIVE_SHARE = 0.1
"""A hidden unit is *active* in an actor when it is positive on more than this share of the batch's states."""


def unit_metrics(layers: Sequence[Tensor], share: float = ACTIVE_SHARE) -> dict[str, float]:
    """How N actors use the hidden units of each layer, on one batch of states. layers: per hidden layer l =
    1..L, the actors' post-ReLU activations [N, B, H_l] (the last one is phi).

    dead_frac_l{l}: the fraction of the layer's units that are zero on every state, averaged over the actors.
    unit_overlap_l{l}: of the units active (positive on more than `share` of the states) in at least one actor,
    the fraction active in more than one: 0 when the actors use disjoint units, which with ReLU phi >= 0 is
    how <phi_i, phi_k> reaches 0; NaN for a single actor or a layer no actor uses. Units are compared by index:
    <phi_i, phi_k> sums phi_i,u phi_k,u over the same index u. unit_overlap repeats the last layer's (the one
    RDR acts on), as diversity_metrics' dead_frac is the last layer's dead_frac_l{L}.
    """
    metrics: dict[str, float] = {}
    for layer, h in enumerate(layers, start=1):
        positive = h > 0  # [N, B, H]
        metrics[f"dead_frac_l{layer}"] = (~positive.any(dim=1)).float().mean().item()
        active = positive.float().mean(dim=1) > share  # [N, H]
        users = active.sum(dim=0)  # actors using each unit
        used = int((users >= 1).sum())
        shared = int((users >= 2).sum())
        metrics[f"unit_overlap_l{layer}"] = shared / used if h.shape[0] > 1 and used else math.nan
    metrics["unit_overlap"] = metrics[f"unit_overlap_l{len(layers)}"]
    return metrics

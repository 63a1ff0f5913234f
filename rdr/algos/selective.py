"""Selective replay for SER-DA (Xu et al., IEEE TNNLS 2025), as the project reconstructs it from the abstract
(docs/algorithms-double-actor.md, "SER-DA"): no code or full text is public, so every rule and number here is
a reconstruction, not the paper's.

Replay states are clustered with mini-batch K-means (standardised states, refit every `refit_every` env
steps on a random subsample, warm-started from the previous centroids); each new transition takes its
nearest centroid. Per actor i and cluster c, JS_{c,i} is the Jensen-Shannon divergence between the stored
actions of c and actor i's behaviour actions on the same states (per-dimension histograms, averaged over
dimensions). Actor i's minibatch draws a fraction `rho` with cluster probability
    p_c proportional to n_c exp(-JS_{c,i} / T), uniform within the cluster,
and the rest uniformly. Before the first fit every draw is uniform.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor
from torch.nn.functional import one_hot

from rdr.config.schema import Check, at_least, positive, within
from rdr.storage.buffer import ReplayBuffer

WINDOW = 1024  # slots weighed afresh on every draw; see SelectiveSampler.sample
Behaviour = Callable[[Tensor], Tensor]  # states [B, O] -> every actor's behaviour action [N, B, A]


@dataclass
class SelectiveSettings:
    """The reconstruction's parameters (spec 6, all unverified); SER-DA's config inherits them."""

    clusters: int = 10
    refit_every: int = 5000  # env steps between two K-means fits
    fit_subsample: int = 50_000  # at most this many transitions per fit
    kmeans_batch: int = 1024
    kmeans_iters: int = 100
    js_every: int = 1000  # gradient steps between two JS estimates
    js_samples: int = 256  # M transitions per cluster for one JS estimate
    js_bins: int = 20
    temperature: float = 0.1 * math.log(2)  # T: a JS gap of 0.1 ln 2 (a tenth of its range) is a factor e
    rho: float = 0.5  # fraction of each minibatch drawn selectively

    def selective_checks(self) -> dict[str, Check]:
        """The check of each setting (SER-DA's config hook includes them); one bin would make every JS 0."""
        counts = ("clusters", "refit_every", "fit_subsample", "kmeans_batch", "kmeans_iters", "js_every", "js_samples")
        return {**{key: positive(getattr(self, key)) for key in counts}, "js_bins": at_least(self.js_bins, 2),
                "temperature": positive(self.temperature), "rho": within(self.rho, 0, 1)}


def nearest(x: Tensor, centroids: Tensor) -> Tensor:
    """Index of the nearest centroid for every row of x."""
    return torch.cdist(x, centroids).argmin(dim=1)


def memberships(labels: Tensor, k: int, dtype: torch.dtype) -> Tensor:
    """One-hot [len(labels), k]: its column sums count the members of each cluster and its transpose times the
    points sums them, without bincount (a host sync on CUDA) or index_add_ (float atomics on CUDA, whose
    order, and so whose rounding, changes between reruns)."""
    return (labels.unsqueeze(1) == torch.arange(k, device=labels.device)).to(dtype)


def kmeans_plus_plus(x: Tensor, k: int) -> Tensor:
    """k-means++ seeding (Arthur & Vassilvitskii 2007): each next centre drawn with probability ~ D(x)^2."""
    centres = [x[torch.randint(len(x), (1,), device=x.device)]]
    dist = torch.cdist(x, centres[0]).squeeze(1) ** 2
    for _ in range(k - 1):
        pick = torch.multinomial(dist + 1e-12, 1)  # the floor keeps duplicates of one point drawable
        centres.append(x[pick])
        dist = torch.minimum(dist, torch.cdist(x, centres[-1]).squeeze(1) ** 2)
    return torch.cat(centres)


def minibatch_kmeans(x: Tensor, centroids: Tensor, iters: int, batch_size: int) -> Tensor:
    """Sculley's mini-batch K-means (WWW 2010): per-centre learning rate 1 / (points seen by that centre)."""
    centroids = centroids.clone()
    seen = torch.zeros(len(centroids), device=x.device)
    for _ in range(iters):
        points = x[torch.randint(len(x), (batch_size,), device=x.device)]
        members = memberships(nearest(points, centroids), len(centroids), x.dtype)
        counts, sums = members.sum(dim=0), members.T @ points
        seen += counts
        # Each centre moves to the running mean of every point it has been assigned (scikit-learn's batch form).
        rate = (counts / seen.clamp_min(1)).unsqueeze(1)
        centroids += rate * (sums / counts.clamp_min(1).unsqueeze(1) - centroids)
    return centroids


def histogram(actions: Tensor, bound: Tensor, bins: int) -> Tensor:
    """Per-dimension counts over `bins` equal bins of [-bound, bound]: [..., M, A] -> [..., A, bins]."""
    index = ((actions + bound) / (2 * bound) * bins).long().clamp(0, bins - 1)
    return one_hot(index, bins).sum(dim=-3).float()


def js_divergence(p_counts: Tensor, q_counts: Tensor) -> Tensor:
    """JS divergence (nats, in [0, ln 2]) of two histograms with Laplace smoothing, averaged over the
    dimension axis: [..., A, bins] -> [...]."""
    p = (p_counts + 1) / (p_counts + 1).sum(dim=-1, keepdim=True)
    q = (q_counts + 1) / (q_counts + 1).sum(dim=-1, keepdim=True)
    m = (p + q) / 2
    js = 0.5 * (p * (p / m).log()).sum(dim=-1) + 0.5 * (q * (q / m).log()).sum(dim=-1)
    return js.mean(dim=-1)


class SelectiveSampler:
    """Per-actor minibatch indices for a replay buffer, and the cluster state behind them."""

    # Labels are not state: every stored transition's label is its nearest current centroid (a refit relabels
    # all), so a resumed sampler recomputes them from the buffer instead of checkpointing capacity integers.
    STATE = ("centroids", "mean", "std", "js", "inserted", "last_fit", "last_ptr", "updates", "window_start",
             "window_inserted")

    def __init__(self, settings: SelectiveSettings, n_actors: int, max_action: Tensor,
                 device: torch.device) -> None:
        self.s, self.n_actors, self.max_action, self.device = settings, n_actors, max_action, device
        self.labels: Tensor | None = None  # cluster of every buffer slot, made at the first observe
        self.centroids: Tensor | None = None  # raw state space, so a refit can re-standardise them
        self.mean = self.std = None
        self.js = torch.zeros(n_actors, settings.clusters, device=device)
        self.inserted = 0  # transitions seen, i.e. env steps
        self.last_fit = 0
        self.last_ptr = 0
        self.updates = 0
        self.window_start = self.window_inserted = 0  # see sample()
        self.tail_cdf: Tensor | None = None

    @property
    def fitted(self) -> bool:
        return self.centroids is not None

    def standardise(self, obs: Tensor) -> Tensor:
        return (obs - self.mean) / self.std

    def label(self, obs: Tensor) -> Tensor:
        """The nearest centroid in standardised state space."""
        return nearest(self.standardise(obs), self.standardise(self.centroids))

    # ----- the schedule ----------------------------------------------------------------------------------
    def observe(self, buffer: ReplayBuffer, behaviour: Behaviour) -> None:
        """Before each gradient step: label the new transitions, refit and re-estimate JS when due."""
        if self.labels is None:
            self.labels = torch.zeros(buffer.capacity, dtype=torch.long, device=self.device)
            if self.fitted:  # resumed from a checkpoint
                self.labels[: buffer.size] = self.label(buffer.data["obs"][: buffer.size])
        new = buffer.size if self.inserted == 0 else (buffer.ptr - self.last_ptr) % buffer.capacity
        if self.fitted and new:
            idx = (self.last_ptr + torch.arange(new, device=self.device)) % buffer.capacity
            self.labels[idx] = self.label(buffer.data["obs"][idx])
        self.inserted += new
        self.last_ptr = buffer.ptr
        refit = self.inserted - self.last_fit >= self.s.refit_every
        if refit:
            self.fit(buffer)
        if self.fitted and (refit or self.updates % self.s.js_every == 0):
            self.estimate_js(buffer, behaviour)
        self.updates += 1

    def fit(self, buffer: ReplayBuffer) -> None:
        obs = buffer.data["obs"][: buffer.size]
        sample = obs[torch.randperm(buffer.size, device=self.device)[: self.s.fit_subsample]]
        self.mean, self.std = sample.mean(dim=0), sample.std(dim=0).clamp_min(1e-6)
        x = self.standardise(sample)
        start = self.standardise(self.centroids) if self.fitted else kmeans_plus_plus(x, self.s.clusters)
        self.centroids = minibatch_kmeans(x, start, self.s.kmeans_iters, self.s.kmeans_batch) * self.std + self.mean
        self.labels[: buffer.size] = self.label(obs)
        self.last_fit = self.inserted
        self.restart_window(buffer)

    def estimate_js(self, buffer: ReplayBuffer, behaviour: Behaviour) -> None:
        """JS_{c,i}: stored vs actor-i behaviour actions on M states drawn uniformly from cluster c."""
        k, m = self.s.clusters, self.s.js_samples
        labels = self.labels[: buffer.size]
        order = labels.argsort()
        bounds = torch.searchsorted(labels[order], torch.arange(k + 1, device=self.device))  # no bincount sync
        starts, counts = bounds[:-1], bounds.diff()
        pos = starts.unsqueeze(1) + (torch.rand(k, m, device=self.device) * counts.unsqueeze(1)).long()
        idx = order[pos.clamp_max(buffer.size - 1)]  # an empty cluster reads junk; its weight n_c = 0 anyway
        stored = histogram(buffer.data["act"][idx], self.max_action, self.s.js_bins)  # [K, A, bins]
        actions = behaviour(buffer.data["obs"][idx].reshape(k * m, -1)).reshape(self.n_actors, k, m, -1)
        self.js = js_divergence(stored.unsqueeze(0), histogram(actions, self.max_action, self.s.js_bins))
        self.restart_window(buffer)

    # ----- sampling ----------------------------------------------------------------------------------------
    def weights(self, slots: Tensor, size: int) -> Tensor:
        """exp(-JS_{c(j),i} / T) for every actor i and buffer slot j (0 for an empty slot): [N, len(slots)],
        float64 so that a cumulative sum over 1e6 transitions stays exact."""
        factor = torch.exp(-self.js / self.s.temperature).double()
        return factor[:, self.labels[slots]] * (slots < size)

    def probabilities(self, size: int) -> Tensor:
        """The probability that one draw for actor i picks transition j, mixing both parts: [N, size]."""
        uniform = torch.full((self.n_actors, size), 1.0 / size, device=self.device, dtype=torch.float64)
        if not self.fitted:
            return uniform
        weight = self.weights(torch.arange(size, device=self.device), size)
        return self.s.rho * weight / weight.sum(dim=1, keepdim=True) + (1 - self.s.rho) * uniform

    def restart_window(self, buffer: ReplayBuffer) -> None:
        """Open a new window at the write pointer; the weights or the slots behind the cached CDF changed."""
        self.window_start, self.window_inserted, self.tail_cdf = buffer.ptr, self.inserted, None

    def sample(self, buffer: ReplayBuffer, k: int, batch_size: int) -> Tensor:
        """[k, B] indices, row i for actor i (k = N): a selective part, then a uniform part.

        The selective part is an inverse CDF over slots weighted exp(-JS_{c(j),i} / T), which draws cluster c
        with p_c ~ n_c exp(-JS/T) and then a slot uniformly within it. Slots are taken in ring order from
        `window_start`: the next WINDOW slots to be written (the window) are weighed afresh on every draw,
        the others (the tail) cannot change before the window is used up, so their cumulative sum is cached.
        A draw costs O(WINDOW), not O(buffer), and stays exact while every step relabels one slot."""
        size, cap = buffer.size, buffer.capacity
        selective = round(self.s.rho * batch_size) if self.fitted else 0
        uniform = torch.randint(0, size, (k, batch_size - selective), device=self.device)
        if selective == 0:
            return uniform
        window = min(WINDOW, cap)
        if self.inserted - self.window_inserted > window:
            self.restart_window(buffer)
        if self.tail_cdf is None:  # after a restart, or a resume (the same slots: the same sums)
            tail = (self.window_start + torch.arange(window, cap, device=self.device)) % cap
            self.tail_cdf = self.weights(tail, size).cumsum(dim=1)
        head = self.weights((self.window_start + torch.arange(window, device=self.device)) % cap, size).cumsum(dim=1)
        head_total = head[:, -1:]
        total = head_total + (self.tail_cdf[:, -1:] if cap > window else 0.0)
        u = torch.rand(k, selective, device=self.device, dtype=torch.float64) * total
        position = torch.searchsorted(head, u, right=True).clamp_max(window - 1)
        if cap > window:
            in_tail = torch.searchsorted(self.tail_cdf, u - head_total, right=True).clamp_max(cap - window - 1)
            position = torch.where(u < head_total, position, window + in_tail)
        return torch.cat([(self.window_start + position) % cap, uniform], dim=1)

    # ----- state -------------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {key: getattr(self, key) for key in self.STATE}

    def load_state_dict(self, state: dict) -> None:
        self.labels = self.tail_cdf = None  # both recomputed from the buffer, exactly as they were
        for key in self.STATE:
            value = state[key]
            setattr(self, key, value.to(self.device) if torch.is_tensor(value) else value)

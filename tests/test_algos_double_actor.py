"""GD3, TDDR, SER-DA and CAL: critic targets and losses by hand, selection rules, N actors, configs, runs.

The by-hand side never calls the ensembles: it takes each member's weights out (tests/helpers.py) and runs
explicit matmuls per member and per sample, so a wrong member, minibatch, target net or mask shows up.
"""

from __future__ import annotations

import copy
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from helpers import (
    CPU,
    SMOKE,
    SPEC,
    B,
    actor_action,
    compose_config,
    filled_buffer,
    jitter,
    launch_run,
    make,
    member_forward,
    q_value,
    random_batch,
    refused,
)
from omegaconf import OmegaConf

import rdr.algos.base
import rdr.run.lifecycle
from rdr.algos import agent_class
from rdr.algos.cal import CALReference
from rdr.algos.darc import DARC
from rdr.algos.gd3 import ACTIVATIONS, GD3, GD3Config, activated_mean
from rdr.algos.selective import SelectiveSampler, SelectiveSettings, histogram, js_divergence
from rdr.algos.serda import SERDA, SERDAConfig, base_config
from rdr.algos.tddr import TDDR
from rdr.storage.buffer import Batch, ReplayBuffer

ROOT = Path(__file__).resolve().parents[1]
MAX = torch.as_tensor(SPEC.max_action)
PAIRED = ["gd3", "tddr", "serda"]
ALL = ["gd3", "tddr", "serda", "cal"]


# ----- helpers ---------------------------------------------------------------------------------------------
def phi(actors, i: int, s: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return member_forward(actors.net, i, s)[1]


def q(critics, m: int, s: torch.Tensor, a: torch.Tensor) -> float:
    with torch.no_grad():
        return float(q_value(critics, m, s, a))


def clip(x: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
    return torch.max(torch.min(x, bound), -bound)


class FixedReplay:
    """Stands in for the buffer: every sample is the given batch."""

    def __init__(self, batch: Batch) -> None:
        self.batch = batch

    def sample(self, k: int, batch_size: int) -> Batch:
        assert (k, batch_size) == tuple(self.batch.rew.shape)
        return self.batch


def fixed_noise(seed: int = 3):
    """A deterministic smoothing-noise draw (already clipped), the same for the same shape."""
    def noise(like: torch.Tensor) -> torch.Tensor:
        g = torch.Generator().manual_seed(seed + like.numel())
        return (torch.rand(like.shape, generator=g) - 0.5) * 0.6 * MAX
    return noise


# ----- GD3 -------------------------------------------------------------------------------------------------
def weight_by_hand(activation: str, x: float, beta: float) -> float:
    """GD3.py's activations (alpha 0.05, root e, bias 0), written out per sample."""
    if activation == "poly":
        return abs(0.05 * x) ** beta
    if activation == "exponential":
        return math.e ** (beta * x)
    if activation == "relu":
        return beta * x
    return 2 * math.exp(beta * x) / (math.exp(beta * x) + math.exp(-beta * x))


@pytest.mark.parametrize(("activation", "act_beta", "imps"), [
    ("poly", 2.0, False), ("exponential", 0.5, False), ("relu", 1.0, False), ("tanh", 0.7, False),
    ("poly", 2.0, True)])
def test_gd3_target_by_hand(monkeypatch, activation, act_beta, imps):
    k_noise = 5
    agent = make("gd3", activation=activation, act_beta=act_beta, noise_samples=k_noise, importance_sampling=imps)
    jitter(agent.actor_target, agent.critic_target)
    batch = random_batch(2)
    raw = torch.randn(2, B, k_noise, 2, generator=torch.Generator().manual_seed(4)) * 0.3  # some beyond the clip
    monkeypatch.setattr(agent, "raw_noise", lambda shape: raw)
    y = agent.critic_targets(batch)
    sigma = 0.2 * MAX
    for i in range(2):  # minibatch i trains critic i, from actor i's target only
        for b in range(B):
            s1 = batch.next_obs[i, b]
            values, weights = [], []
            for k in range(k_noise):
                action = clip(actor_action(agent.actor_target, i, s1) + clip(raw[i, b, k], 0.5 * MAX), MAX)
                values.append(min(q(agent.critic_target, m, s1, action) for m in range(2)))
            for k in range(k_noise):
                w = weight_by_hand(activation, values[k] - max(values), act_beta)
                if imps:
                    density = torch.exp(-raw[i, b, k].double() ** 2 / (2 * sigma**2)) / (sigma * math.sqrt(2 * math.pi))
                    w /= float(torch.prod(density))  # the pdf of the UNclipped noise
                weights.append(w)
            v = sum(w * x for w, x in zip(weights, values, strict=True)) / sum(weights)
            expected = float(batch.rew[i, b]) + 0.99 * float(batch.not_done[i, b]) * v
            assert float(y[i, b]) == pytest.approx(expected, rel=1e-5, abs=1e-5)


def operator(activation: str, values: list[float], **kw) -> float:
    cfg = GD3Config(name="gd3", activation=activation, **kw)
    qs = torch.tensor([values], dtype=torch.float64)
    return float(activated_mean(qs, ACTIVATIONS[activation](qs - qs.max(), cfg))[0])


def test_gd3_operator_limits():
    values = [1.0, 3.0, 2.0]
    assert operator("exponential", values, act_beta=1e4) == pytest.approx(3.0)  # softmax -> max
    assert operator("exponential", values, act_beta=1e-9) == pytest.approx(2.0)  # -> mean
    # poly: weights |0.05 x|^2 = 0.01, 0, 0.0025: the max sample gets none, the value leans low.
    cfg = GD3Config(name="gd3")
    qs = torch.tensor(values)
    assert ACTIVATIONS["poly"](qs - qs.max(), cfg).tolist() == pytest.approx([0.01, 0.0, 0.0025])
    assert operator("poly", values) == pytest.approx((0.01 * 1 + 0.0025 * 2) / 0.0125)
    for activation in ACTIVATIONS:  # all equal: 0/0 for poly and relu without the guard
        assert operator(activation, [2.5, 2.5, 2.5]) == pytest.approx(2.5)


def test_gd3_rejects_an_unknown_activation():
    # softmax: the reference's default, which HEAD GD3.py cannot run
    assert "algo.activation='softmax': choose one of" in refused(GD3Config(name="gd3", activation="softmax"))


# ----- TDDR ------------------------------------------------------------------------------------------------
def test_tddr_target_by_hand(monkeypatch):
    agent = make("tddr")
    jitter(agent.actor_target, agent.critic_target)
    batch = random_batch(2)
    monkeypatch.setattr(agent, "smoothing_noise", fixed_noise())
    eps = fixed_noise()(torch.empty(2 * B, 2))  # one draw per transition, shared by both target actors
    y = agent.critic_targets(batch)
    for i in range(2):
        for b in range(B):
            s, a, s1 = batch.obs[i, b], batch.act[i, b], batch.next_obs[i, b]
            r, nd = float(batch.rew[i, b]), float(batch.not_done[i, b])
            qbar = min(q(agent.critic_target, m, s, a) for m in range(2))
            v = [min(q(agent.critic_target, m, s1, clip(actor_action(agent.actor_target, j, s1) + eps[i * B + b], MAX))
                     for m in range(2)) for j in range(2)]
            if nd == 0:
                assert float(y[i, b]) == pytest.approx(r, abs=1e-6)  # both candidates give r
                continue
            # The chosen value is the candidate closer to (Qbar - r) / (gamma (1 - d)).
            aim = (qbar - r) / 0.99
            chosen = v[0] if abs(v[0] - aim) <= abs(v[1] - aim) else v[1]
            assert float(y[i, b]) == pytest.approx(r + 0.99 * chosen, rel=1e-5, abs=1e-5)


def test_tddr_ties_go_to_the_first_actor_and_n_actors_take_the_argmin(monkeypatch):
    agent = make("tddr", n_actors=3, gamma=0.5)  # gamma 0.5 keeps every delta exact in binary
    batch = Batch(obs=torch.zeros(1, 3, 3), act=torch.zeros(1, 3, 2), rew=torch.zeros(1, 3),
                  next_obs=torch.zeros(1, 3, 3), not_done=torch.tensor([[1.0, 1.0, 0.0]]))
    monkeypatch.setattr(agent, "replayed_value", lambda batch: torch.ones(1, 3))  # Qbar = 1: aim V = 2
    values = torch.tensor([[[1.0, 3.0, 5.0]], [[3.0, 1.5, 7.0]], [[1.0, 2.0, 9.0]]])  # [N, K, B]
    # sample 0: |delta| = 0.5, 0.5, 0.5 -> actor 1; sample 1: 0.5, 0.25, 0 -> actor 3; sample 2: done -> actor 1
    assert agent.combine(values, batch).tolist() == [[1.0, 2.0, 5.0]]


# ----- CAL -------------------------------------------------------------------------------------------------
class NoiseSequence:
    """Hands out the given noise draws in order: r~'s eps first, then the target's eps'."""

    def __init__(self, *draws: torch.Tensor) -> None:
        self.draws = list(draws)

    def __call__(self, like: torch.Tensor) -> torch.Tensor:
        assert like.shape == self.draws[0].shape  # one draw [B, A], shared by all actors
        return self.draws.pop(0)


def cal_noise() -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(5)
    return tuple((torch.rand(B, 2, generator=g) - 0.5) * 0.6 * MAX for _ in range(2))


@pytest.mark.parametrize(("n_actors", "pure_al"), [(2, False), (3, False), (2, True)])
def test_cal_target_by_hand(monkeypatch, n_actors, pure_al):
    agent = make("cal", n_actors=n_actors, pure_al=pure_al)
    jitter(agent.critic_target)
    assert agent.actor_target is None
    batch = random_batch(1)
    eps, eps_next = cal_noise()
    monkeypatch.setattr(agent, "smoothing_noise", NoiseSequence(eps, eps_next))
    with torch.no_grad():
        y = agent.critic_targets(batch)
    target = agent.critic_target
    for i in range(n_actors):
        p = (i + 1) % n_actors  # N = 2: critic 1 bootstraps from Q'_2 and critic 2 from Q'_1
        for b in range(B):
            s, a, s1 = batch.obs[0, b], batch.act[0, b], batch.next_obs[0, b]
            # r~: target critics, CURRENT actors, at s (not s'), smoothed with eps.
            baseline = q(target, i, s, a) if pure_al else min(q(target, i, s, a), q(target, p, s, a))
            advantage = 0.019 * (baseline - q(target, i, s, clip(actor_action(agent.actors, i, s) + eps[b], MAX)))
            bootstrap = q(target, p, s1, clip(actor_action(agent.actors, i, s1) + eps_next[b], MAX))
            expected = float(batch.rew[0, b]) + advantage + 0.99 * float(batch.not_done[0, b]) * bootstrap
            assert float(y[i, b]) == pytest.approx(expected, rel=1e-5, abs=1e-6)


def test_cal_advantage_uses_s_target_critics_and_is_not_masked_by_done(monkeypatch):
    agent = make("cal")
    jitter(agent.critic_target)
    batch = random_batch(1)
    batch.not_done.zero_()  # every transition terminal: y = r + r~ exactly

    def target(agent, batch):
        monkeypatch.setattr(agent, "smoothing_noise", NoiseSequence(*cal_noise()))
        with torch.no_grad():
            return agent.critic_targets(batch)

    y = target(agent, batch)
    assert (y - batch.rew).abs().min() > 1e-4  # r~ survives d = 1
    moved_next = Batch(batch.obs, batch.act, batch.rew, batch.next_obs + 5.0, batch.not_done)
    assert torch.equal(target(agent, moved_next), y)  # nothing of r~ reads s'
    jitter(agent.critics)
    assert torch.equal(target(agent, batch), y)  # nor the online critics
    jitter(agent.actors)
    assert not torch.allclose(target(agent, batch), y)  # but the current actors, at s


class ScoreByFirstDim(torch.nn.Module):
    """A stand-in critic ensemble with Q_m(s, a) = (m + 1) * a_0."""

    def __init__(self, m: int) -> None:
        super().__init__()
        self.scale = torch.arange(1.0, m + 1)

    def forward(self, obs, act, members=None):
        if act.dim() == 3:  # member m on input m
            return self.scale[:, None] * act[..., 0]
        return self.scale[:, None] * act[:, 0]  # every member on the shared input: [M, B]


@pytest.mark.parametrize(("firsts", "chosen"), [
    ([0.3, 0.3], 1), ([0.5, 0.3], 0), ([0.3, 0.5], 1), ([0.2, 0.5, 0.5], 2), ([0.6, 0.5, 0.5], 0)])
def test_cal_acts_by_the_sum_of_critics_ties_to_the_last(firsts, chosen):
    agent = make("cal", n_actors=len(firsts))
    agent.critics = ScoreByFirstDim(len(firsts))
    actions = torch.tensor([[f, 0.1 * j] for j, f in enumerate(firsts)])
    assert torch.equal(agent.select(torch.zeros(1, 3), actions), actions[chosen])


@pytest.mark.parametrize("name", ["gd3", "tddr"])
def test_paired_methods_act_by_their_own_critic_ties_to_the_first(name):
    agent = make(name)
    agent.critics = ScoreByFirstDim(2)  # Q_i(s, mu_i(s)) = (i + 1) * a_0
    actions = torch.tensor([[0.4, 0.0], [0.2, 0.1]])
    assert torch.equal(agent.select(torch.zeros(1, 3), actions), actions[0])  # 0.4 vs 0.4: a tie
    actions = torch.tensor([[0.4, 0.0], [0.3, 0.1]])
    assert torch.equal(agent.select(torch.zeros(1, 3), actions), actions[1])


def actor_gradients(agent, batch: Batch, keep: int | None) -> dict[str, torch.Tensor]:
    """The gradients update_actors steps the actors with; keep=i drops every other actor's loss terms.
    (Adam's first step is about lr * sign(g), which would hide a stray gradient: compare g itself.)"""
    agent = copy.deepcopy(agent)
    if keep is not None:
        mask = torch.zeros(agent.n_actors)
        mask[keep] = 1.0
        policy, rdr = agent.policy_loss, agent.rdr_loss
        agent.policy_loss = lambda *args: policy(*args) * mask
        agent.rdr_loss = lambda *args: rdr(*args) * mask
    agent.update_actors(batch)
    return {name: p.grad.clone() for name, p in agent.actors.named_parameters()}


def test_cal_each_actor_update_ignores_the_other_actors_loss():
    agent = make("cal", beta=0.5)  # a large beta, so a missing detach would show
    batch = random_batch(1)
    joint = actor_gradients(agent, batch, keep=None)
    for i in range(2):
        alone = actor_gradients(agent, batch, keep=i)
        for name, value in joint.items():
            torch.testing.assert_close(value[i], alone[name][i], rtol=0, atol=1e-7)


@pytest.mark.parametrize("n_actors", [2, 5, 15, 25])
def test_cal_runs_with_many_actors(n_actors):
    agent = make("cal", n_actors=n_actors, beta=0.001)
    buffer = filled_buffer()
    for _ in range(2):
        logs = agent.update(buffer)
    assert all(torch.isfinite(v) for v in logs.values()) and "rdr_loss" in logs
    assert agent.critics.m == n_actors and agent.act(np.zeros(3), explore=True).shape == (2,)


def test_cal_reference_defaults():
    agent = make("cal_reference")
    assert isinstance(agent, CALReference)
    cfg = agent.cfg
    assert (cfg.gamma, cfg.actor_lr, cfg.critic_lr, cfg.cal_beta, cfg.policy_freq) == (0.98, 3e-4, 3e-4, 0.019, 1)
    for net in (agent.actors.net, agent.critics.net):
        for lin in [*net.hidden, net.head]:
            assert torch.count_nonzero(lin.bias) == 0
            for w in lin.weight:  # [in, out]: orthonormal columns, or rows when in < out
                gram = w.T @ w if w.shape[0] >= w.shape[1] else w @ w.T
                torch.testing.assert_close(gram, torch.eye(len(gram)), atol=1e-5, rtol=0)
    for online, target in zip(agent.critics.parameters(), agent.critic_target.parameters(), strict=True):
        assert torch.equal(online, target)


# ----- the update, by hand -----------------------------------------------------------------------------------
def base_of(agent):
    return agent.base if isinstance(agent, SERDA) else agent


@pytest.mark.parametrize("name", ALL)
def test_update_losses_by_hand(monkeypatch, name):
    # SER-DA over TDDR, whose critic loss is the plain MSE (DARC's regulariser is DARC's to test).
    agent = make(name, beta=0.01, **({"base": "tddr"} if name == "serda" else {}))
    core = base_of(agent)
    jitter(core.critic_target)
    monkeypatch.setattr(core, "smoothing_noise", fixed_noise())
    if isinstance(core, GD3):
        raw = torch.randn(2, B, core.cfg.noise_samples, 2) * 0.3
        monkeypatch.setattr(core, "raw_noise", lambda shape: raw)
    batch = random_batch(core.n_batches)
    with torch.no_grad():
        y = core.critic_targets(batch)  # by hand in the target tests above
    before = copy.deepcopy(core)
    replay = FixedReplay(batch)
    if isinstance(agent, SERDA):  # the buffer goes to the sampler; the base sees the selected batch
        monkeypatch.setattr("rdr.algos.serda.SelectiveReplay", lambda buffer, sampler: FixedReplay(batch))
        replay = filled_buffer()
    logs = agent.update(replay)
    n = core.n_actors
    critic_loss = actor_loss = rdr = 0.0
    for i in range(n):
        row = i if core.n_batches > 1 else 0  # the minibatch of pair i
        for b in range(B):
            s, a = batch.obs[row, b], batch.act[row, b]
            critic_loss += (q(before.critics, i, s, a) - float(y[i, b])) ** 2 / B
            # Actor i: -Q_i(s, mu_i(s)) under the UPDATED critic i, with the actors before their step.
            actor_loss -= q(core.critics, i, s, actor_action(before.actors, i, s)) / B
            rdr += sum(float(phi(before.actors, i, s) @ phi(before.actors, k, s)) for k in range(n) if k != i) / B
    assert float(logs["critic_loss"]) == pytest.approx(critic_loss, rel=1e-5)
    assert float(logs["actor_loss"]) == pytest.approx(actor_loss, rel=1e-5)
    assert float(logs["rdr_loss"]) == pytest.approx(rdr, rel=1e-5)


@pytest.mark.parametrize("name", PAIRED)
def test_every_pair_is_updated_once_per_env_step(name):
    """The reference alternates pairs ((1, 2) for GD3, (2, 1) for TDDR by total_it parity); the batched step
    updates every pair once per env step, all at once, so no ordering is left to check but this."""
    agent = make(name, beta=0.001)
    core = base_of(agent)
    actors, critics = copy.deepcopy(core.actors), copy.deepcopy(core.critics)
    targets = copy.deepcopy(core.actor_target)
    agent.update(filled_buffer())
    tau = core.cfg.tau
    for old, new, old_t, new_t in zip(actors.parameters(), core.actors.parameters(), targets.parameters(),
                                      core.actor_target.parameters(), strict=True):
        for i in range(2):
            assert not torch.equal(old[i], new[i])  # actor i stepped
            torch.testing.assert_close(new_t[i], (1 - tau) * old_t[i] + tau * new[i])  # one soft update
    for old, new in zip(critics.parameters(), core.critics.parameters(), strict=True):
        assert all(not torch.equal(old[i], new[i]) for i in range(2))


@pytest.mark.parametrize("name", ALL)
def test_beta_zero_never_calls_the_regulariser(monkeypatch, name):
    def forbidden(*args, **kwargs):
        raise AssertionError("the regulariser ran with beta = 0")

    monkeypatch.setattr(rdr.algos.base, "distinguishability", forbidden)
    fast_fit = {"refit_every": 32, "js_every": 1, "clusters": 3, "kmeans_batch": 32, "kmeans_iters": 5}
    extra = fast_fit if name == "serda" else {}  # SER-DA fits at once, so its selective path runs too
    buffer = filled_buffer()
    agent = make(name, beta=0.0, **extra)
    for _ in range(3):
        assert "rdr_loss" not in agent.update(buffer)
    with pytest.raises(AssertionError, match="regulariser"):
        make(name, beta=0.001, **extra).update(buffer)  # the patch is where the agents call it


# ----- SER-DA ----------------------------------------------------------------------------------------------
def blobs(n_per: int = 40, seed: int = 6) -> tuple[ReplayBuffer, np.ndarray]:
    """A buffer whose states form three far-apart blobs; returns it and each transition's blob."""
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, -5.0], [0.0, 12.0, 4.0]])
    which = np.repeat(np.arange(3), n_per)
    rng.shuffle(which)
    buffer = ReplayBuffer(3, 2, 3 * n_per + 8, CPU)
    for c in which:
        buffer.add(centres[c] + rng.normal(size=3) * 0.3, rng.uniform(-1, 1, 2) * MAX.numpy(), 0.0,
                   rng.normal(size=3), False)
    return buffer, which


def settings(**kw) -> SelectiveSettings:
    return SelectiveSettings(**{"clusters": 3, "refit_every": 100, "kmeans_batch": 32, "kmeans_iters": 30,
                                "js_samples": 64, **kw})


def identity_behaviour(n: int):
    return lambda obs: torch.zeros(n, len(obs), 2)


def test_serda_is_its_base_until_the_first_fit():
    torch.manual_seed(0)
    serda = make("serda", beta=0.001, base="tddr", base_params={})
    plain = make("tddr", beta=0.001)
    assert isinstance(serda.base, TDDR) and not serda.sampler.fitted
    buffer = filled_buffer()
    for agent in (serda, plain):
        torch.manual_seed(7)
        agent.update(buffer)
    for a, b in zip(serda.base.actors.parameters(), plain.actors.parameters(), strict=True):
        assert torch.equal(a, b)  # same draws, same target and losses: the base's own code


def test_serda_bases_and_their_params():
    assert isinstance(make("serda").base, DARC)
    agent = make("serda", base="gd3", base_params={"activation": "exponential", "act_beta": 0.5})
    assert isinstance(agent.base, GD3) and agent.base.cfg.activation == "exponential"
    assert agent.base.cfg.hidden == [8] and agent.base.cfg.batch_size == B  # shared values pass through
    for bad, says in (({"base": "cal"}, "algo.base='cal'"), ({"base_params": {"nu": "high"}}, "algo.base_params="),
                      ({"base_params": {"bogus": 1}}, "Key 'bogus' not in 'DARCConfig'"),
                      ({"rho": 1.5}, "algo.rho=1.5")):
        assert says in refused(SERDAConfig(name="serda", **bad))


@pytest.mark.parametrize(("env", "nu"), [("hopper", 0.15), ("humanoid", 0.05), ("nav2d_v1", 0.1)])
def test_serda_over_darc_gets_darcs_per_task_values(env, nu):
    """conf/algo_env/darc_<task>.yaml configures SER-DA's DARC as it configures DARC itself; the user's
    base_params win."""
    cfg = composed("algo=serda", f"env={env}")
    assert base_config(cfg.algo).nu == composed("algo=darc", f"env={env}").algo.nu == nu
    overridden = composed("algo=serda", f"env={env}", "+algo.base_params.nu=0.3")
    assert base_config(overridden.algo).nu == 0.3


def test_serda_over_another_base_does_not_get_darcs_values():
    cfg = composed("algo=serda", "algo.base=gd3", "env=hopper")
    base = base_config(cfg.algo)
    assert isinstance(base, GD3Config) and not hasattr(base, "nu")
    with pytest.raises(ValueError, match="must fit algo.base=gd3's config"):  # DARC's key given to GD3 is refused
        base_config(composed("algo=serda", "algo.base=gd3", "env=hopper", "+algo.base_params.nu=0.15").algo)


def test_kmeans_finds_the_blobs_and_labels_new_states():
    torch.manual_seed(0)
    buffer, which = blobs()
    sampler = SelectiveSampler(settings(), 2, MAX, CPU)
    sampler.observe(buffer, identity_behaviour(2))
    assert sampler.fitted and sampler.inserted == buffer.size
    labels = sampler.labels[: buffer.size].numpy()
    assert all(len(set(labels[which == c])) == 1 for c in range(3)) and len(set(labels)) == 3
    buffer.add(np.array([10.2, 0.1, -4.9]), np.zeros(2), 0.0, np.zeros(3), False)  # a new blob-1 state
    sampler.observe(buffer, identity_behaviour(2))
    assert sampler.labels[buffer.size - 1] == labels[which == 1][0]


def test_histogram_and_js_by_hand():
    actions = torch.tensor([[[-1.0, 0.5], [0.2, -0.5], [0.99, 0.0]]])  # [1, M=3, A=2], bound [1, 0.5], 4 bins
    counts = histogram(actions, MAX, 4)
    assert counts.tolist() == [[[1, 0, 1, 1], [1, 0, 1, 1]]]
    p, q_ = torch.tensor([[3.0, 0.0]]), torch.tensor([[0.0, 1.0]])  # one dim, 2 bins
    ps, qs = np.array([4, 1]) / 5, np.array([1, 2]) / 3  # Laplace: counts + 1
    m = (ps + qs) / 2
    js = 0.5 * np.sum(ps * np.log(ps / m)) + 0.5 * np.sum(qs * np.log(qs / m))
    assert float(js_divergence(p, q_)) == pytest.approx(js, rel=1e-5)
    same = torch.tensor([[5.0, 2.0, 0.0]])
    assert float(js_divergence(same, same)) == 0.0
    disjoint = float(js_divergence(torch.tensor([[1e6, 0.0]]), torch.tensor([[0.0, 1e6]])))
    assert 0.9 * math.log(2) < disjoint <= math.log(2)


def test_sampling_weights_follow_cluster_size_and_js():
    torch.manual_seed(0)
    buffer, _ = blobs()
    s = settings()
    sampler = SelectiveSampler(s, 2, MAX, CPU)
    assert torch.allclose(sampler.probabilities(buffer.size), torch.full((2, buffer.size), 1 / buffer.size,
                                                                         dtype=torch.float64))
    sampler.observe(buffer, identity_behaviour(2))
    sampler.js = torch.tensor([[0.0, 0.1, 0.6], [0.6, 0.0, 0.0]])
    labels = sampler.labels[: buffer.size]
    n_c = torch.bincount(labels, minlength=3).double()
    probs = sampler.probabilities(buffer.size)
    for i in range(2):
        factor = n_c * torch.exp(-sampler.js[i].double() / s.temperature)
        p_c = factor / factor.sum()  # p_c ~ n_c exp(-JS / T)
        for c in range(3):
            in_c = probs[i, labels == c]
            expected = s.rho * p_c[c] / n_c[c] + (1 - s.rho) / buffer.size  # uniform within c, plus the mix
            torch.testing.assert_close(in_c, torch.full_like(in_c, float(expected)))
    draws = torch.cat([sampler.sample(buffer, 2, 400) for _ in range(50)], dim=1)  # [2, 20000]
    for i in range(2):
        freq = torch.bincount(labels[draws[i]], minlength=3).double() / draws.shape[1]
        by_cluster = torch.stack([probs[i, labels == c].sum() for c in range(3)])
        torch.testing.assert_close(freq, by_cluster, atol=0.02, rtol=0)


def test_windowed_draws_follow_the_exact_probabilities(monkeypatch):
    monkeypatch.setattr("rdr.algos.selective.WINDOW", 16)  # so that a 128-slot ring has a cached tail
    torch.manual_seed(0)
    buffer, _ = blobs()  # 120 of 128 slots filled
    sampler = SelectiveSampler(settings(), 2, MAX, CPU)
    sampler.observe(buffer, identity_behaviour(2))
    sampler.js = torch.tensor([[0.0, 0.05, 0.2], [0.2, 0.0, 0.1]])
    sampler.restart_window(buffer)
    rng = np.random.default_rng(0)
    for step in range(30):  # fills the ring, wraps, and outruns the window twice
        buffer.add(rng.normal(size=3) * 5, np.zeros(2), 0.0, np.zeros(3), False)
        sampler.observe(buffer, identity_behaviour(2))
        if step in (3, 12, 29):
            n = 50_000
            selective = sampler.sample(buffer, 2, 2 * n)[:, :n]  # rho = 0.5: the first half
            exact = sampler.weights(torch.arange(buffer.capacity), buffer.size)
            exact = exact / exact.sum(dim=1, keepdim=True)
            for i in range(2):
                freq = torch.bincount(selective[i], minlength=buffer.capacity).double() / n
                torch.testing.assert_close(freq, exact[i], atol=0.003, rtol=0)


def test_sampler_schedule_and_state_roundtrip(monkeypatch):
    monkeypatch.setattr("rdr.algos.selective.WINDOW", 16)
    torch.manual_seed(0)
    buffer, _ = blobs()
    sampler = SelectiveSampler(settings(refit_every=130, js_every=3), 2, MAX, CPU)
    calls = []
    for method in ("fit", "estimate_js"):
        original = getattr(sampler, method)
        monkeypatch.setattr(sampler, method, lambda *a, _m=method, _f=original: (calls.append(_m), _f(*a)))

    def step(*samplers: SelectiveSampler) -> None:
        buffer.add(np.ones(3) * len(calls), np.zeros(2), 0.0, np.zeros(3), False)
        for each in samplers:
            each.observe(buffer, identity_behaviour(2))

    sampler.observe(buffer, identity_behaviour(2))  # 120 transitions: below refit_every, uniform still
    assert not sampler.fitted and calls == []
    for _ in range(12):  # the ring of 128 wraps after 8: new transitions still counted one by one
        step(sampler)
    assert sampler.inserted == 132 and sampler.last_fit == 130
    assert calls == ["fit", "estimate_js", "estimate_js"]  # at 130 inserted; then on observe 12 (12 % 3 == 0)
    sampler.sample(buffer, 2, 8)  # caches the tail
    step(sampler)
    clone = SelectiveSampler(sampler.s, 2, MAX, CPU)
    clone.load_state_dict(copy.deepcopy(sampler.state_dict()))
    step(sampler, clone)  # the resumed one relabels the buffer and rebuilds the same tail
    assert torch.equal(clone.labels, sampler.labels)
    torch.manual_seed(1)
    drawn = sampler.sample(buffer, 2, 16)
    torch.manual_seed(1)
    assert torch.equal(clone.sample(buffer, 2, 16), drawn)


# ----- configs and runs ------------------------------------------------------------------------------------
def composed(*overrides: str):
    """The config object `python launch.py OVERRIDES...` would run."""
    return OmegaConf.to_object(compose_config(*overrides))


@pytest.mark.parametrize(("name", "expected"), [
    ("gd3", {"activation": "poly", "act_beta": 2.0, "act_alpha": 0.05, "noise_samples": 50, "policy_freq": 1,
             "importance_sampling": False}),
    ("tddr", {"policy_freq": 1}),
    ("serda", {"base": "darc", "clusters": 10, "refit_every": 5000, "fit_subsample": 50_000, "js_every": 1000,
               "temperature": pytest.approx(0.1 * math.log(2)), "rho": 0.5}),
    ("cal", {"cal_beta": 0.019, "policy_freq": 1, "gamma": 0.99, "actor_lr": 1e-3, "orthogonal_init": False}),
    ("cal_reference", {"gamma": 0.98, "actor_lr": 3e-4, "critic_lr": 3e-4, "orthogonal_init": True})])
def test_config_composes(name, expected):
    cfg = composed(f"algo={name}")
    assert isinstance(cfg.algo, agent_class(name).config_class) and cfg.algo.name == name
    assert cfg.algo.default_actors == 2 and {k: getattr(cfg.algo, k) for k in expected} == expected


def test_serda_config_takes_a_base_and_its_params():
    cfg = composed("algo=serda", "algo.base=gd3", "+algo.base_params.activation=tanh")
    assert cfg.algo.base_params == {"activation": "tanh"}
    bad_base = composed("algo=serda", "algo.base=cal").algo
    assert "algo.base='cal': choose one of ['darc', 'gd3', 'tddr']" in refused(bad_base)


@pytest.mark.parametrize("overrides", [
    ["algo=gd3", "beta=0"],
    ["algo=tddr"],
    ["algo=serda", "algo.base=tddr", "algo.refit_every=150", "algo.js_every=20", "algo.clusters=3",
     "algo.fit_subsample=100"],
    ["algo=cal", "n_actors=5"],
    ["algo=cal_reference", "beta=0"]], ids=lambda o: "-".join(o[:2]))
def test_smoke_run_through_launch(tmp_path, overrides):
    result = launch_run(tmp_path, *overrides, *SMOKE, "env.max_episode_steps=50")
    assert result["status"] == "completed" and result["steps"] == 300 and math.isfinite(result["final_return"])


def test_serda_resumes_exactly_after_a_kill(tmp_path):
    """The sampler's clusters, JS and schedule are checkpointed; its labels are recomputed on resume."""
    run = [sys.executable, str(ROOT / "launch.py"), "algo=serda", "algo.refit_every=110", "algo.js_every=20",
           "algo.clusters=3", "algo.fit_subsample=100", "budget=smoke", "budget.total_steps=400",
           "budget.checkpoint_every=130", "budget.final_window=200", "env.max_episode_steps=60", "algo.hidden=[8]",
           "algo.batch_size=8", "threads=1", "progress=false"]

    def launch(root: Path) -> subprocess.Popen:
        return subprocess.Popen([*run, f"run_root={root}"], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)

    def finish(proc: subprocess.Popen) -> str:
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-3000:]
        return out

    whole, killed = tmp_path / "whole", tmp_path / "killed"
    finish(launch(whole))
    proc = launch(killed)
    deadline = time.time() + 300
    while not list(killed.glob("**/checkpoint.pt")):  # the first one falls after the first fit (step 110)
        assert proc.poll() is None and time.time() < deadline, "no checkpoint appeared"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert "resuming" in finish(launch(killed))
    for log in ("eval.csv", "train.csv"):
        a, b = (pd.read_csv(next(root.glob(f"**/{log}"))) for root in (whole, killed))
        pd.testing.assert_frame_equal(*(t.drop(columns=["wall_time_s", "env_steps_per_s"], errors="ignore")
                                        for t in (a, b)))


# ----- learning: minutes each, run with -m slow ------------------------------------------------------------
LEARNING = ["budget.total_steps=6000", "budget.start_steps=1000", "budget.eval_every=1000",
            "budget.final_window=2000", "budget.eval_episodes=1", "algo.hidden=[64,64]", "algo.batch_size=64",
            "threads=1"]


@pytest.mark.slow
@pytest.mark.parametrize("overrides", [["algo=gd3"], ["algo=tddr"], ["algo=serda", "algo.refit_every=2000"],
                                       ["algo=cal"]], ids=lambda o: o[0])
def test_learns_2dnav_v1(tmp_path, overrides):
    cfg = composed(*overrides, "env=nav2d_v1", f"run_root={tmp_path}", "progress=false", *LEARNING)
    final = rdr.run.lifecycle.run(cfg, tmp_path / "run")
    print(f"{overrides}: final return {final:.1f}")
    assert final > -500  # an untrained actor scores about -2000 over its 1000 steps (uniform random: -1246)

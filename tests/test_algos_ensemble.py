"""CCEP and TEEN: targets, losses and gradients by hand, acting, RDR gating, state, config, runs.

The by-hand side runs each network member as explicit matmuls on its weights (tests/helpers.py), so it
shares no code path with rdr.learning.nets or the algorithms; gradients by hand are autograd through that side.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import (
    CPU,
    NAV_SPEC,
    SMOKE,
    actor_action,
    assert_states_equal,
    compose_config,
    drive,
    explode,
    jitter,
    launch_run,
    make,
    member_forward,
    q_value,
    random_batch,
    refused,
    roundtrip,
    train_columns,
)
from omegaconf import OmegaConf

import rdr.algos.base
from rdr.algos import agent_class
from rdr.algos.ccep import CCEP, CCEPConfig
from rdr.algos.teen import TEEN, TEENConfig
from rdr.envs import make_env
from rdr.storage.buffer import Batch, ReplayBuffer

MAX_A, GAMMA = float(NAV_SPEC.max_action[0]), 0.99


# ----- helpers ------------------------------------------------------------------------------------------
def keep_gradients(agent, monkeypatch) -> None:
    """Turn the actor's optimiser step into a no-op, so the gradients it was given can be read."""
    monkeypatch.setattr(agent.actor_opt, "step", lambda: None)


def ccep(n: int = 5, beta: float = 0.0, **cfg) -> CCEP:
    return make("ccep", n, beta, spec=NAV_SPEC, **cfg)


def teen(n: int = 3, beta: float = 0.0, **cfg) -> TEEN:
    return make("teen", n, beta, spec=NAV_SPEC, **cfg)


# ----- CCEP ----------------------------------------------------------------------------------------------
def ccep_q(critics, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(Q1, Q2) by hand: critic head 0, and head 1 negated."""
    return q_value(critics, 0, obs, act), -q_value(critics, 1, obs, act)


def with_context(obs: torch.Tensor, k: int, n: int) -> torch.Tensor:
    return torch.cat([obs, torch.eye(n)[k].expand(obs.shape[0], -1)], dim=-1)


def test_ccep_critic_target_uses_next_context_and_negated_head(monkeypatch) -> None:
    agent = ccep()
    jitter(agent.actor_target, agent.critic_target)
    batch = random_batch(1, seed=1, spec=NAV_SPEC, terminal=1)
    contexts = torch.tensor([0, 3, 1, 4])
    noise = torch.tensor([[0.01, -0.02], [0.03, 0.0], [-0.05, 0.05], [0.02, 0.01]])
    monkeypatch.setattr(agent, "next_contexts", lambda b: contexts)
    monkeypatch.setattr(agent, "smoothing_noise", lambda like: noise)
    with torch.no_grad():
        y = agent.critic_targets(batch)
        next_obs = batch.next_obs[0]
        x = torch.cat([next_obs, torch.eye(5)[contexts]], dim=-1)  # each next state under its own c'
        a_next = (actor_action(agent.actor_target.net, 0, x) + noise).clamp(-MAX_A, MAX_A)
        q1, q2 = ccep_q(agent.critic_target, next_obs, a_next)
        expected = batch.rew[0] + GAMMA * batch.not_done[0] * torch.min(q1, q2)
    torch.testing.assert_close(y, expected[None], rtol=1e-5, atol=1e-6)


def test_ccep_critic_loss_by_hand() -> None:
    agent = ccep()
    batch = random_batch(1, seed=2, spec=NAV_SPEC, terminal=1)
    y = torch.randn(1, 4)
    with torch.no_grad():
        q1, q2 = ccep_q(agent.critics, batch.obs[0], batch.act[0])
        expected = ((q1 - y[0]) ** 2).mean() + ((q2 - y[0]) ** 2).mean()
        torch.testing.assert_close(agent.critic_loss(batch, y), expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("n", [2, 5, 7])
def test_ccep_actor_loss_and_gradient_by_hand(n: int, monkeypatch) -> None:
    """(1/N) sum_k [-mean style_{k mod 5}(Q1, Q2)(s, pi(s, e_k)) + beta sum_{j!=k} <phi_k, sg phi_j>]."""
    beta = 0.5
    agent = ccep(n, beta)
    batch = random_batch(1, seed=3, spec=NAV_SPEC, terminal=1)
    keep_gradients(agent, monkeypatch)
    logs = agent.update_actors(batch)

    obs, net = batch.obs[0], agent.actors.net.net
    styles = [lambda q1, q2: torch.min(q1, q2), lambda q1, q2: torch.max(q1, q2), lambda q1, q2: q1,
              lambda q1, q2: q2, lambda q1, q2: (q1 + q2) / 2]
    phis, objective = [], 0.0
    for k in range(n):
        out, phi = member_forward(net, 0, with_context(obs, k, n))
        q1, q2 = ccep_q(agent.critics, obs, MAX_A * torch.tanh(out))
        objective = objective + styles[k % 5](q1, q2).mean()
        phis.append(phi)
    actor_loss = -objective / n
    rdr = sum((phis[i] * phis[k].detach()).sum(-1).mean() for i in range(n) for k in range(n) if k != i)
    grads = torch.autograd.grad(actor_loss + beta * rdr / n, agent.actor_params)

    torch.testing.assert_close(logs["actor_loss"], actor_loss.detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(logs["rdr_loss"], rdr.detach(), rtol=1e-5, atol=1e-6)
    for p, g in zip(agent.actor_params, grads):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)


def test_ccep_weighs_rdr_against_one_contexts_policy_loss_by_beta() -> None:
    """Context k's loss is (1/N)(L_o,k + beta L_k). Row k of the first layer's one-hot weights is reached by
    context k's forward only (the partners' phi are detached), so the agent's gradient there is
    w_o grad L_o,k + w_r grad L_k; both gradients by hand, then w_o = 1/N and w_r / w_o = beta."""
    n, beta, k = 5, 0.3, 2
    agent = ccep(n, beta)
    batch = random_batch(1, seed=3, spec=NAV_SPEC, terminal=1)
    obs, net = batch.obs[0], agent.actors.net.net
    first = net.hidden[0].weight  # [1, obs_dim + N, hidden]; row obs_dim + k multiplies context k's one-hot
    row = NAV_SPEC.obs_dim + k
    loss, _ = agent.actor_objective(batch)
    total = torch.autograd.grad(loss, first)[0][0, row]

    phis = [member_forward(net, 0, with_context(obs, j, n)) for j in range(n)]
    q1, q2 = ccep_q(agent.critics, obs, MAX_A * torch.tanh(phis[k][0]))
    policy_k = -q1.mean()  # context 2's style is Q1 (min, max, Q1, Q2, mean)
    rdr_k = sum((phis[k][1] * phis[j][1].detach()).sum(-1).mean() for j in range(n) if j != k)
    by_hand = torch.stack([torch.autograd.grad(term, first, retain_graph=True)[0][0, row]
                           for term in (policy_k, rdr_k)], dim=-1)  # [hidden, 2]
    w_o, w_r = torch.linalg.lstsq(by_hand, total.unsqueeze(-1)).solution.squeeze(-1)
    torch.testing.assert_close(w_o, torch.tensor(1 / n), rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(w_r / w_o, torch.tensor(beta), rtol=1e-4, atol=1e-6)


class ScriptedRng:
    """Stands in for the agent's numpy generator: scripted contexts, zero exploration noise."""

    def __init__(self, draws: list[int]) -> None:
        self.draws = list(draws)

    def integers(self, high: int) -> int:
        return self.draws.pop(0)

    def normal(self, loc, scale, size):
        return np.zeros(size)


def test_ccep_acts_under_a_fresh_context_each_step_and_evaluates_context_0() -> None:
    agent = ccep()
    obs = np.array([0.3, -0.2], dtype=np.float32)

    def by_hand(k: int) -> np.ndarray:
        with torch.no_grad():
            return actor_action(agent.actors.net, 0, with_context(torch.as_tensor(obs)[None], k, 5))[0].numpy()

    agent.rng = ScriptedRng([3, 1, 4])
    for k in (3, 1, 4):
        np.testing.assert_allclose(agent.act(obs, explore=True), by_hand(k), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(agent.eval_act(obs), by_hand(0), rtol=1e-5, atol=1e-7)

    agent.rng = np.random.default_rng(0)
    seen = set()
    for _ in range(100):
        agent.act(obs, explore=True)
        seen.add(agent.context)
    assert seen == set(range(5))  # every context is drawn, one per step


def test_ccep_actor_outputs_are_the_contexts_of_one_network() -> None:
    agent = ccep()
    obs = torch.randn(6, 2)
    with torch.no_grad():
        actions, phi = agent.actor_outputs(obs)
        assert actions.shape == (5, 6, 2) and phi.shape == (5, 6, 8)
        for k in range(5):
            torch.testing.assert_close(phi[k], member_forward(agent.actors.net.net, 0, with_context(obs, k, 5))[1])
            torch.testing.assert_close(actions[k], actor_action(agent.actors.net, 0, with_context(obs, k, 5)))


def test_ccep_needs_two_contexts() -> None:
    assert "n_actors=1: ccep takes 2 or more actors" in refused(CCEPConfig(name="ccep"), n_actors=1)


# ----- TEEN ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["full", "no_disc"])
def test_teen_critic_target_by_hand(variant: str, monkeypatch) -> None:
    """y_k = r_k + alpha max(log D(k|s_k,a_k), log 1e-3) + gamma nd_k min(Q'_k1, Q'_k2)(s'_k, a'_k)."""
    n, alpha = 3, 0.5
    agent = teen(n, teen_variant=variant, alpha=alpha)
    jitter(agent.actor_target, agent.critic_target)
    batch = random_batch(n, seed=4, spec=NAV_SPEC, terminal=1)
    noise = 0.02 * torch.randn(n, 4, 2, generator=torch.Generator().manual_seed(5))
    monkeypatch.setattr(agent, "smoothing_noise", lambda like: noise)
    if variant == "full":
        with torch.no_grad():
            agent.discriminator.head.bias[0, 0, 0] = -30.0  # log D(0 | .) far below the floor log 1e-3
    with torch.no_grad():
        y = agent.critic_targets(batch)
        for k in range(n):
            s_next = batch.next_obs[k]
            a_next = (actor_action(agent.actor_target, k, s_next) + noise[k]).clamp(-MAX_A, MAX_A)
            q = torch.min(q_value(agent.critic_target, k, s_next, a_next), q_value(agent.critic_target, n + k,
                                                                                   s_next, a_next))
            expected = batch.rew[k] + GAMMA * batch.not_done[k] * q
            if variant == "full":
                logits, _ = member_forward(agent.discriminator, 0, torch.cat([batch.obs[k], batch.act[k]], -1))
                log_d = torch.log_softmax(logits, dim=-1)[:, k]
                if k == 0:
                    assert (log_d < math.log(1e-3)).all()  # the floor is exercised
                expected = expected + alpha * torch.clamp(log_d, min=math.log(1e-3))
            torch.testing.assert_close(y[k], expected, rtol=1e-5, atol=1e-6)


def test_teen_bonus_is_never_positive_and_ends_at_a_terminal_transition() -> None:
    """A terminal transition's target is r + alpha log D(k | s, a), its own step's bonus and nothing after.
    The bonus is <= 0 (0 only where D is sure of k), so staying out of a terminal state never pays."""
    n, alpha = 3, 0.5
    agent = teen(n, alpha=alpha)
    jitter(agent.actor_target, agent.critic_target)
    batch = random_batch(n, seed=4, spec=NAV_SPEC, terminal=1)
    head = agent.discriminator.head
    with torch.no_grad():
        head.weight.zero_()
        head.bias.copy_(torch.tensor([12.0, 0.0, 0.0]))  # D = softmax(12, 0, 0) on every (s, a)
    log_d = torch.log_softmax(torch.tensor([12.0, 0.0, 0.0]), dim=0).clamp_min(math.log(1e-3))
    assert log_d[0] > -1e-4 and (log_d[1:] == math.log(1e-3)).all()  # one sure member, two floored
    terminal = Batch(batch.obs, batch.act, batch.rew, batch.next_obs, torch.zeros(n, 4))
    living = Batch(batch.obs, batch.act, batch.rew, batch.next_obs, torch.ones(n, 4))
    with torch.no_grad():
        y_end, y_on = agent.critic_targets(terminal), agent.critic_targets(living)
    torch.testing.assert_close(y_end, batch.rew + alpha * log_d[:, None], rtol=0, atol=1e-6)
    assert (y_on - y_end).abs().min() > 1e-3  # a living transition bootstraps; the terminal one does not

    with torch.no_grad():  # any discriminator: the bonus lies in [log 1e-3, 0], -log N where D cannot tell
        head.bias.zero_()
        torch.testing.assert_close(agent.diversity_bonus(batch.obs, batch.act), torch.full((n, 4), -math.log(n)))
        for p in agent.discriminator.parameters():
            p.normal_(0.0, 3.0)
        bonus = agent.diversity_bonus(batch.obs, batch.act)
    assert bonus.max() <= 0.0 and bonus.min() >= math.log(1e-3)


def test_teen_twin_critics_train_on_their_members_batch() -> None:
    n = 3
    agent = teen(n)
    batch = random_batch(n, seed=6, spec=NAV_SPEC, terminal=1)
    y = torch.randn(n, 4)
    expected = 0.0
    with torch.no_grad():
        for k in range(n):
            for head in (k, n + k):
                expected += ((q_value(agent.critics, head, batch.obs[k], batch.act[k]) - y[k]) ** 2).mean()
        torch.testing.assert_close(agent.critic_loss(batch, y), expected, rtol=1e-5, atol=1e-6)


def test_teen_actor_loss_and_gradient_by_hand(monkeypatch) -> None:
    """sum_k -mean Q_k1(s_k, pi_k(s_k)) + beta sum_k sum_{j!=k} mean <phi_k(s_k), sg phi_j(s_k)>."""
    n, beta = 3, 0.5
    agent = teen(n, beta)
    batch = random_batch(n, seed=7, spec=NAV_SPEC, terminal=1)
    keep_gradients(agent, monkeypatch)
    logs = agent.update_actors(batch)

    actor_loss, rdr = 0.0, 0.0
    for k in range(n):
        s = batch.obs[k]
        actor_loss = actor_loss - q_value(agent.critics, k, s, actor_action(agent.actors, k, s)).mean()
        phi_k = member_forward(agent.actors.net, k, s)[1]
        for j in range(n):
            if j != k:
                rdr = rdr + (phi_k * member_forward(agent.actors.net, j, s)[1].detach()).sum(-1).mean()
    grads = torch.autograd.grad(actor_loss + beta * rdr, agent.actor_params)

    torch.testing.assert_close(logs["actor_loss"], actor_loss.detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(logs["rdr_loss"], rdr.detach(), rtol=1e-5, atol=1e-6)
    for p, g in zip(agent.actor_params, grads):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)


def test_teen_one_member_per_episode_and_mean_action_evaluation() -> None:
    agent = teen(3, expl_noise=0.0)
    obs = np.array([0.1, 0.2], dtype=np.float32)
    with torch.no_grad():
        by_hand = [actor_action(agent.actors, k, torch.as_tensor(obs)[None])[0].numpy() for k in range(3)]
    members = []
    for _ in range(30):
        member = agent.member
        for _ in range(3):  # the whole episode acts with the member drawn at its start
            np.testing.assert_allclose(agent.act(obs, explore=True), by_hand[member], rtol=1e-5, atol=1e-7)
            assert agent.member == member
        agent.on_episode_end(0.0)
        members.append(member)
    assert set(members) == {0, 1, 2}
    np.testing.assert_allclose(agent.eval_act(obs), np.mean(by_hand, axis=0), rtol=1e-5, atol=1e-7)


def test_teen_discriminator_learns_only_from_the_agents_own_transitions(monkeypatch) -> None:
    agent = teen(3)
    env = make_env("RDR/Nav2D-v1", 0, max_episode_steps=4)
    buffer = ReplayBuffer(2, 2, 64, CPU)
    for _ in range(10):  # the loop's random start steps, marked by their action
        buffer.add(np.zeros(2), np.full(2, 0.05), 0.0, np.zeros(2), False)
    seen = []
    forward = agent.discriminator.forward
    monkeypatch.setattr(agent.discriminator, "forward", lambda x, *a: seen.append(x.clone()) or forward(x, *a))
    members = []
    obs, _ = env.reset()
    for step in range(12):
        members.append(agent.member)
        action = agent.act(obs, explore=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, reward, obs, terminated)
        logs = agent.update(buffer)
        assert torch.isfinite(logs["disc_loss"])
        if step % 4 == 3:
            agent.on_episode_end(0.0)
    torch.testing.assert_close(agent.labels[10:22], torch.tensor(members))
    assert len(set(members)) > 1
    d_inputs = torch.cat([x for x in seen if x.shape[0] == agent.cfg.batch_size])  # the D training batches
    assert not (d_inputs[:, 2:] == 0.05).all(dim=1).any()


def test_teen_rejects_an_unknown_variant() -> None:
    assert "algo.teen_variant='bogus': choose one of" in refused(TEENConfig(name="teen", teen_variant="bogus"))


# ----- both: RDR gating, state -------------------------------------------------------------------------
@pytest.mark.parametrize("build", [ccep, teen], ids=["ccep", "teen"])
def test_beta_zero_never_calls_the_regulariser(build, monkeypatch) -> None:
    monkeypatch.setattr(rdr.algos.base, "distinguishability", explode)
    env = make_env("RDR/Nav2D-v1", 0, max_episode_steps=5)
    drive(build(beta=0.0), env, ReplayBuffer(2, 2, 100, CPU), 12, start_steps=4)
    with pytest.raises(AssertionError, match="regulariser"):  # the patch is where the agents call it
        drive(build(beta=0.1), env, ReplayBuffer(2, 2, 100, CPU), 12, start_steps=4)


@pytest.mark.parametrize("build", [ccep, lambda **kw: teen(teen_variant="full", **kw),
                                  lambda **kw: teen(teen_variant="no_disc", **kw)],
                         ids=["ccep", "teen", "teen_no_disc"])
def test_state_dict_round_trip_continues_identically(build) -> None:
    env = make_env("RDR/Nav2D-v1", 0, max_episode_steps=5)
    agent, buffer = build(beta=0.1), ReplayBuffer(2, 2, 100, CPU)
    drive(agent, env, buffer, 15, start_steps=5)  # stops at an episode boundary, as checkpoints do
    saved, saved_buffer, torch_rng = roundtrip(agent.state_dict()), copy.deepcopy(buffer), torch.get_rng_state()
    first = drive(agent, env, buffer, 12)

    torch.manual_seed(123)
    other = build(beta=0.1)
    other.rng = np.random.default_rng(99)
    other.load_state_dict(saved)
    torch.set_rng_state(torch_rng)
    second = drive(other, env, saved_buffer, 12)
    np.testing.assert_array_equal(np.array(first), np.array(second))
    assert_states_equal(agent.state_dict(), other.state_dict())


# ----- configuration and end-to-end runs -----------------------------------------------------------------
@pytest.mark.parametrize(("name", "config_class", "actors"), [("ccep", CCEPConfig, 5), ("teen", TEENConfig, 5)])
def test_config_composes(name: str, config_class: type, actors: int) -> None:
    cfg = OmegaConf.to_object(compose_config(f"algo={name}"))
    assert isinstance(cfg.algo, config_class) and cfg.algo.name == name
    assert cfg.algo.default_actors == actors and cfg.algo.policy_freq == 2
    assert agent_class(name).config_class is config_class
    if name == "teen":
        assert cfg.algo.teen_variant == "full"


@pytest.mark.parametrize("name", ["ccep", "teen"])
def test_smoke_run_through_launch(name: str, tmp_path: Path) -> None:
    result = launch_run(tmp_path, f"algo={name}", *SMOKE, "env.max_episode_steps=50")
    assert result["status"] == "completed" and result["steps"] == 300 and math.isfinite(result["final_return"])
    columns = train_columns(tmp_path)
    assert {"critic_loss", "actor_loss", "rdr_loss"} <= columns
    assert name != "teen" or "disc_loss" in columns


@pytest.mark.slow
@pytest.mark.parametrize("overrides", [["algo=ccep"], ["algo=teen"], ["algo=teen", "algo.teen_variant=no_disc"]],
                         ids=["ccep", "teen", "teen_no_disc"])
def test_learns_nav2d_v1(overrides: list[str], tmp_path: Path) -> None:
    """An untrained actor scores about -2000 on 2DNav-v1 (uniform random actions: -1246 +- 320); a
    learned one reaches the goal (above -60)."""
    result = launch_run(tmp_path, *overrides, "env=nav2d_v1", "budget.total_steps=8000", "budget.start_steps=1000",
                    "budget.eval_every=1000", "budget.final_window=2000", "budget.eval_episodes=1",
                    "algo.hidden=[64,64]", "threads=1", timeout=3600)
    print(overrides, "final return", result["final_return"])
    assert result["final_return"] > -200

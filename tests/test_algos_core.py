"""TD3, SAC and DARC: critic targets and losses recomputed by hand on tiny batches with fixed weights."""

import functools
import math

import numpy as np
import pytest
import torch
from helpers import SPEC, actor_action, filled_buffer, launch_run, make, member_forward, q_value, random_batch, refused
from torch.distributions import Normal, TanhTransform, TransformedDistribution

import rdr.algos.base as base
from rdr.algos import REGISTRY, EnvSpec
from rdr.envs import make_env
from rdr.learning.nets import GaussianActorEnsemble
from rdr.storage.buffer import Batch, ReplayBuffer

MAX_A = torch.as_tensor(SPEC.max_action)
make = functools.partial(make, hidden=[5], gamma=0.9)  # the hand computations' networks
random_batch = functools.partial(random_batch, terminal=1)  # the hand computations read transition 1 as terminal


def fixed_noise(agent, k: int, b: int):
    noise = (torch.rand(k * b, 2, generator=torch.Generator().manual_seed(7)) - 0.5) * 0.4
    agent.smoothing_noise = lambda like: noise
    return noise.reshape(k, b, 2)


# ----- TD3 -------------------------------------------------------------------------------------------
def test_td3_target_and_losses_by_hand():
    agent = make("td3", 1)
    batch = random_batch(1, 4)
    noise = fixed_noise(agent, 1, 4)[0]
    y = agent.critic_targets(batch)[0]
    s, a, r, s2, nd = (t[0] for t in (batch.obs, batch.act, batch.rew, batch.next_obs, batch.not_done))
    a2 = torch.clamp(actor_action(agent.actor_target, 0, s2) + noise, -MAX_A, MAX_A)
    q_next = torch.min(q_value(agent.critic_target, 0, s2, a2), q_value(agent.critic_target, 1, s2, a2))
    torch.testing.assert_close(y, r + 0.9 * nd * q_next)
    assert nd[1] == 0 and torch.isclose(y[1], r[1])  # a true terminal does not bootstrap

    loss = agent.critic_loss(batch, y.unsqueeze(0))
    want = ((q_value(agent.critics, 0, s, a) - y) ** 2).mean() + ((q_value(agent.critics, 1, s, a) - y) ** 2).mean()
    torch.testing.assert_close(loss, want)

    actions, _ = agent.actors(batch.obs)
    policy = agent.policy_loss(batch.obs, actions)
    torch.testing.assert_close(policy[0], -q_value(agent.critics, 0, s, actor_action(agent.actors, 0, s)).mean())


def test_td3_delays_actor_and_target_updates_to_every_second_iteration():
    agent = make("td3", 1)
    buf = filled_buffer()
    snapshot = lambda module: [p.detach().clone() for p in module.parameters()]  # noqa: E731
    actor0, target0, critic0 = snapshot(agent.actors), snapshot(agent.critic_target), snapshot(agent.critics)
    logs = agent.update(buf)
    assert "actor_loss" not in logs
    assert all(torch.equal(a, b) for a, b in zip(actor0, agent.actors.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(target0, agent.critic_target.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic0, agent.critics.parameters()))
    assert "actor_loss" in agent.update(buf)
    assert not all(torch.equal(a, b) for a, b in zip(actor0, agent.actors.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(target0, agent.critic_target.parameters()))


# ----- DARC ------------------------------------------------------------------------------------------
def darc_target_by_hand(agent, batch: Batch, noise: torch.Tensor, nu: float) -> torch.Tensor:
    ys = []
    for i in range(2):  # minibatch i
        s2 = batch.next_obs[i]
        values = []
        for j in range(2):  # target actor j, the same noise for both
            a2 = torch.clamp(actor_action(agent.actor_target, j, s2) + noise[i], -MAX_A, MAX_A)
            values.append(torch.min(q_value(agent.critic_target, 0, s2, a2), q_value(agent.critic_target, 1, s2, a2)))
        v = nu * torch.min(values[0], values[1]) + (1 - nu) * torch.max(values[0], values[1])
        ys.append(batch.rew[i] + 0.9 * batch.not_done[i] * v)
    return torch.stack(ys)


@pytest.mark.parametrize("nu", [0.1, 1.0, 0.0])
def test_darc_target_mixes_min_and_max_over_actors(nu):
    agent = make("darc", 2, nu=nu)
    batch = random_batch(2, 4)
    noise = fixed_noise(agent, 2, 4)
    torch.testing.assert_close(agent.critic_targets(batch), darc_target_by_hand(agent, batch, noise, nu))


@pytest.mark.parametrize("n", [2, 3])
def test_darc_critic_loss_and_gradients_by_hand(n):
    """Loss and every critic's gradient: TD error on its own minibatch plus lambda * the mean over j != i
    of MSE(Q_i, stopgrad Q_j) on minibatch i (no gradient flows into the partners through the term)."""
    agent = make("darc", n, reg=0.3)
    batch = random_batch(n, 4)
    y = torch.randn(n, 4)
    want = 0.0
    for i in range(n):
        s, a = batch.obs[i], batch.act[i]
        qi = q_value(agent.critics, i, s, a)
        reg = sum(((qi - q_value(agent.critics, j, s, a).detach()) ** 2).mean() for j in range(n) if j != i)
        want = want + ((qi - y[i]) ** 2).mean() + 0.3 * reg / (n - 1)
    params = list(agent.critics.parameters())
    got = agent.critic_loss(batch, y)
    torch.testing.assert_close(got, want)
    for g_got, g_want in zip(torch.autograd.grad(got, params), torch.autograd.grad(want, params)):
        torch.testing.assert_close(g_got, g_want)


def test_darc_policy_loss_and_unregularised_critic_loss():
    agent = make("darc", 2, reg=0.0)
    batch = random_batch(2, 4)
    y = torch.randn(2, 4)
    plain = sum(((q_value(agent.critics, i, batch.obs[i], batch.act[i]) - y[i]) ** 2).mean() for i in range(2))
    torch.testing.assert_close(agent.critic_loss(batch, y), plain)

    actions, _ = agent.actors(batch.obs)
    policy = agent.policy_loss(batch.obs, actions)
    for i in range(2):
        s = batch.obs[i]
        torch.testing.assert_close(policy[i], -q_value(agent.critics, i, s, actor_action(agent.actors, i, s)).mean())


def test_darc_rdr_term_compares_partners_on_each_actors_own_minibatch():
    agent = make("darc", 3, beta=0.01)
    batch = random_batch(3, 4)
    _, phi = agent.actors(batch.obs)
    got = agent.rdr_loss(batch, phi)
    for i in range(3):
        own = member_forward(agent.actors.net, i, batch.obs[i])[1]
        want = sum((own * member_forward(agent.actors.net, k, batch.obs[i])[1]).sum(-1).mean()
                   for k in range(3) if k != i)
        torch.testing.assert_close(got[i], want)


def test_darc_acts_with_the_actor_its_own_critic_rates_highest_ties_to_actor_one():
    agent = make("darc", 2)
    obs = torch.zeros(1, 3)
    actions = torch.tensor([[0.3, 0.1], [-0.2, 0.4]])
    q = {"value": torch.tensor([[1.0], [2.0]])}
    agent.critics = lambda o, a, members=None: q["value"]
    torch.testing.assert_close(agent.select(obs, actions), actions[1])
    q["value"] = torch.tensor([[2.0], [2.0]])
    torch.testing.assert_close(agent.select(obs, actions), actions[0])


# ----- SAC -------------------------------------------------------------------------------------------
def sac_sample_by_hand(actors, obs, eps):
    """The action and its log-probability in the squashed space [-1, 1]^A, by torch.distributions."""
    out, _ = member_forward(actors.net, 0, obs)
    mean, raw = out.chunk(2, dim=-1)
    log_std = -5.0 + 0.5 * 7.0 * (torch.tanh(raw) + 1)
    tanh = TanhTransform(cache_size=1)  # log_prob of tanh(u) then uses u itself, not atanh(tanh(u))
    dist = TransformedDistribution(Normal(mean, log_std.exp()), [tanh])
    squashed = tanh(mean + log_std.exp() * eps)
    return MAX_A * squashed, dist.log_prob(squashed).sum(-1)


def test_sac_log_prob_does_not_depend_on_the_action_bound():
    """log pi is measured in [-1, 1]^A: the same weights under bound 1 and bound 0.1 (2DNav) give the same
    log-probabilities, bit for bit; under bound 1 (MuJoCo) it is the pre-change formula, bit for bit."""
    torch.manual_seed(0)
    unit = GaussianActorEnsemble(2, 3, 2, [8], torch.ones(2), -5.0, 2.0)
    nav = GaussianActorEnsemble(2, 3, 2, [8], torch.full((2,), 0.1), -5.0, 2.0)
    nav.load_state_dict({**unit.state_dict(), "max_action": nav.max_action})
    obs = torch.randn(6, 3)
    draws = []
    for actors in (unit, nav):
        torch.manual_seed(3)
        draws.append(actors.sample(obs))
    (a_unit, logp_unit), (a_nav, logp_nav) = draws
    assert torch.equal(logp_unit, logp_nav) and torch.equal(a_nav, 0.1 * a_unit)
    # The formula before the change, log(max_action (1 - tanh^2) + 1e-6), at max_action = 1.
    mean, log_std, _ = unit._heads(obs)
    torch.manual_seed(3)
    u = mean + log_std.exp() * torch.randn_like(mean)
    gauss = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    old = (gauss - torch.log(unit.max_action * (1 - torch.tanh(u) ** 2) + 1e-6)).sum(-1)
    assert torch.equal(logp_unit, old)


def nav2d_buffer(steps: int) -> ReplayBuffer:
    """Uniformly random transitions of 2DNav-v1 (action bound 0.1)."""
    env = make_env("RDR/Nav2D-v1", seed=0, max_episode_steps=200)
    buf = ReplayBuffer(2, 2, steps, torch.device("cpu"))
    obs, _ = env.reset()
    for _ in range(steps):
        act = env.action_space.sample()
        next_obs, rew, terminated, truncated, _ = env.step(act)
        buf.add(obs, act, rew, next_obs, terminated)
        obs = env.reset()[0] if terminated or truncated else next_obs
    return buf


@pytest.fixture
def one_thread():
    """Many small updates: one torch thread (two spin against each other on a loaded 2-core machine)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_sac_temperature_stays_bounded_under_a_small_action_bound(one_thread):
    """With log pi in the bound's units, 2DNav's E[log pi] >= 2 ln(1/0.2) > -|A| for every policy, so
    log alpha rose by about the learning rate at every update (alpha 1 -> 1.25 here, past 1e3 after 23k
    updates). In [-1, 1]^A the initial policy's entropy is above the target -|A|: alpha falls (to 0.79)."""
    spec = EnvSpec(obs_dim=2, act_dim=2, max_action=np.full(2, 0.1, dtype=np.float32))
    cfg = REGISTRY["sac"].config_class(name="sac", hidden=[32, 32], batch_size=32)
    torch.manual_seed(0)
    agent = REGISTRY["sac"](spec, cfg, 1, 0.0, torch.device("cpu"), seed=0)
    buf = nav2d_buffer(500)
    alphas = torch.stack([agent.update(buf)["alpha"] for _ in range(800)])
    assert alphas.max() <= 1.0 and alphas[-1] < 0.85


def test_sac_target_and_actor_loss_by_hand():
    agent = make("sac", 1, init_alpha=0.5)
    batch = random_batch(1, 4)
    torch.manual_seed(11)
    y = agent.critic_targets(batch)[0]
    torch.manual_seed(11)
    eps = torch.randn(4, 2)
    s2 = batch.next_obs[0]
    a2, logp = sac_sample_by_hand(agent.actors, s2, eps)
    q = torch.min(q_value(agent.critic_target, 0, s2, a2), q_value(agent.critic_target, 1, s2, a2))
    torch.testing.assert_close(y, batch.rew[0] + 0.9 * batch.not_done[0] * (q - 0.5 * logp))


def test_sac_actor_loss_and_temperature_step_by_hand():
    agent = make("sac", 1, init_alpha=0.5)
    batch = random_batch(1, 4)
    s = batch.obs[0]
    torch.manual_seed(5)
    eps = torch.randn(4, 2)
    a, logp = sac_sample_by_hand(agent.actors, s, eps)
    want = (0.5 * logp - torch.min(q_value(agent.critics, 0, s, a), q_value(agent.critics, 1, s, a))).mean()
    torch.manual_seed(5)
    alpha_before = agent.alpha.clone()
    logs = agent.update_actors(batch)
    torch.testing.assert_close(logs["actor_loss"], want)
    # J(alpha) = -alpha * mean(log pi + H_target), H_target = -|A|: alpha rises iff the entropy is too low.
    entropy_gap = (logp.detach() - 2.0).mean()
    torch.testing.assert_close(logs["alpha_loss"], -(0.5 * entropy_gap))
    assert (agent.alpha > alpha_before) == (entropy_gap > 0)


@pytest.mark.slow
def test_sac_reaches_the_2dnav_v1_goal_box(tmp_path):
    """An untrained actor scores about -2000 on 2DNav-v1; a policy that hovers next to the goal without
    entering its 0.01 box pays at least 0.01 per step, -10 over the 1000 steps. Above -5: it ends episodes
    in the box. The temperature starts on the scale of the task's rewards (0.01 per step near the goal):
    from the default alpha = 1 it falls by about the learning rate per update and needs more than 20k
    updates to get there (docs/fidelity.md, "SAC under action bounds other than 1")."""
    result = launch_run(tmp_path, "algo=sac", "beta=0", "env=nav2d_v1", "algo.init_alpha=0.01",
                        "budget.total_steps=8000", "budget.start_steps=1000", "budget.eval_every=1000",
                        "budget.final_window=2000", "budget.eval_episodes=1", "algo.hidden=[64,64]", "threads=1",
                        timeout=3600)
    print("sac final return", result["final_return"])
    assert result["final_return"] > -5


# ----- shared rules ------------------------------------------------------------------------------------
def test_beta_zero_never_calls_the_regulariser(monkeypatch):
    def boom(*args, **kwargs):
        raise AssertionError("regulariser called")

    monkeypatch.setattr(base, "distinguishability", boom)
    buf = filled_buffer()
    agent = make("darc", 2, beta=0.0)
    for _ in range(3):
        agent.update(buf)
    with pytest.raises(AssertionError, match="regulariser called"):
        make("darc", 2, beta=0.001).update(buf)


@pytest.mark.parametrize(("name", "n"), [("td3", 1), ("darc", 2), ("cal", 2), ("ccep", 5)])
def test_compiled_update_runs_the_same_objectives(name, n):
    """compile=true wraps the two objectives in torch.compile. With the `eager` backend (dynamo's tracing,
    no code generation: seconds instead of a minute) the updates must equal the uncompiled ones bit for bit."""
    buf = filled_buffer()
    params = []
    for compiled in (False, True):
        agent = make(name, n, beta=0.001 if n > 1 else 0.0)
        if compiled:
            agent.compile(backend="eager")
        torch.manual_seed(3)
        for _ in range(3):
            agent.update(buf)
        params.append(torch.cat([p.flatten() for part in (agent.actors, agent.critics) for p in part.parameters()]))
    assert torch.equal(params[0], params[1])


def test_same_seed_same_updates_bit_for_bit():
    buf = filled_buffer()
    params = []
    for _ in range(2):
        agent = make("darc", 2, beta=0.001)
        torch.manual_seed(3)
        for _ in range(4):
            agent.update(buf)
        params.append(torch.cat([p.flatten() for p in agent.actors.parameters()]))
    assert torch.equal(params[0], params[1])


@pytest.mark.parametrize(("name", "n", "ok"), [("td3", 1, True), ("td3", 2, False), ("sac", 2, False),
                                               ("darc", 1, False), ("darc", 2, True), ("darc", 5, True),
                                               ("darc", 15, True), ("darc", 25, True)])
def test_actor_counts(name, n, ok):
    if not ok:
        assert f"n_actors={n}: {name} takes" in refused(REGISTRY[name].config_class(name=name), n_actors=n)
        return
    agent = make(name, n)
    logs = agent.update(filled_buffer())
    assert torch.isfinite(logs["critic_loss"])
    assert agent.act(np.zeros(3, dtype=np.float32), explore=True).shape == (2,)


def all_subclasses(cls: type) -> list[type]:
    return [sub for direct in cls.__subclasses__() for sub in (direct, *all_subclasses(direct))]


def test_the_base_builds_every_agent_and_checks_no_config():
    """One construction contract: Agent.__init__ is the only constructor (a base adds its parts in `build`, a
    method its own in `setup`), and no config class checks its values when it is made: rdr.setup.validation does,
    through each config's `checks` hook, before any directory exists (tests/test_algo_checks.py)."""
    agents = all_subclasses(base.Agent)
    assert {"ActorCritic", "CEMRL", "GradientLearner", "SERDA", "TEEN"} <= {cls.__name__ for cls in agents}
    assert [cls.__name__ for cls in agents if "__init__" in vars(cls)] == []
    configs = {cls for agent in REGISTRY.values() for cls in agent.config_class.__mro__}
    assert [cls.__name__ for cls in configs if "__post_init__" in vars(cls)] == []

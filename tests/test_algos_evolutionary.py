"""CMAES and CEPG (one CEM-RL implementation): parameter vectors, the gradient actors' losses by hand,
the generation loop's step accounting in the real training loop, RDR gating, state, config, runs.

The by-hand side runs each network member as explicit matmuls on its weights (tests/helpers.py)."""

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
    filled_buffer,
    jitter,
    launch_run,
    make,
    member_forward,
    q_value,
    refused,
    roundtrip,
    train_columns,
)
from omegaconf import OmegaConf

import rdr.algos.evolutionary as evolutionary
from rdr.algos import agent_class
from rdr.algos.evolutionary import CEMRL, CEPG, CMAES, CEPGConfig, CMAESConfig, load_vectors, parameter_vectors
from rdr.config.identity import identity_of
from rdr.envs import make_env
from rdr.learning.nets import ActorEnsemble
from rdr.learning.population import SepCEM, SepCMAES
from rdr.loop.train import Trainer
from rdr.setup.build import run_parts
from rdr.setup.validation import validate
from rdr.storage.buffer import Batch, ReplayBuffer
from rdr.storage.records import RunDirectory

MAX_A, GAMMA = float(NAV_SPEC.max_action[0]), 0.99
AGENTS = {"cmaes": (CMAES, CMAESConfig), "cepg": (CEPG, CEPGConfig)}


# ----- helpers ------------------------------------------------------------------------------------------
def cem(name: str = "cepg", n: int = 4, beta: float = 0.0, seed: int = 0, **cfg) -> CEMRL:
    return make(name, n, beta, seed, spec=NAV_SPEC, **cfg)


def run_generation(agent: CEMRL, buffer: ReplayBuffer, episode_steps: int = 3) -> None:
    """One episode per individual through the hooks, in the loop's order (act, update, episode end)."""
    obs = np.zeros(2, dtype=np.float32)
    for j in range(agent.n_actors):
        for _ in range(episode_steps):
            agent.act(obs, explore=True)
            agent.update(buffer)
        agent.on_episode_end(float(j))


# ----- parameter vectors --------------------------------------------------------------------------------
def test_parameter_vectors_are_per_member_flattenings_and_load_back() -> None:
    torch.manual_seed(0)
    population = ActorEnsemble(3, 2, 2, [8, 4], torch.full((2,), MAX_A))
    vectors = parameter_vectors(population)
    for j in range(3):
        member = torch.nn.utils.parameters_to_vector([p[j] for p in population.parameters()])
        torch.testing.assert_close(vectors[j], member, rtol=0, atol=0)
    other = ActorEnsemble(3, 2, 2, [8, 4], torch.full((2,), MAX_A))
    load_vectors(other, vectors.flip(0))
    obs = torch.randn(5, 2)
    torch.testing.assert_close(other(obs)[0], population(obs)[0].flip(0), rtol=0, atol=0)


@pytest.mark.parametrize(("name", "strategy"), [("cmaes", SepCMAES), ("cepg", SepCEM)])
def test_one_implementation_two_strategies(name: str, strategy: type) -> None:
    agent = cem(name)
    assert type(agent).__mro__[1] is CEMRL and isinstance(agent.es, strategy)
    # the population is the strategy's first sample, the evaluation actor its mean (a fresh actor)
    init = parameter_vectors(agent.mean_actor)[0].double().numpy()
    replay = strategy(init.size, init, pop_size=4, seed=0)
    np.testing.assert_allclose(parameter_vectors(agent.population).double().numpy(), replay.ask(), rtol=1e-6,
                               atol=1e-7)
    np.testing.assert_allclose(init, agent.es.mean, rtol=1e-6, atol=1e-7)
    assert agent.n_grad == 2


# ----- the gradient actors ------------------------------------------------------------------------------
def test_critic_target_uses_the_loaded_individuals_target(monkeypatch) -> None:
    agent = cem()
    learner = agent.learner
    jitter(learner.critic_target)
    learner.load(1)
    gen = torch.Generator().manual_seed(1)
    batch = Batch(obs=torch.randn(1, 4, 2, generator=gen), act=torch.zeros(1, 4, 2),
                  rew=torch.randn(1, 4, generator=gen), next_obs=torch.randn(1, 4, 2, generator=gen),
                  not_done=torch.tensor([[1.0, 0.0, 1.0, 1.0]]))
    noise = torch.tensor([[0.01, -0.02], [0.05, 0.0], [-0.03, 0.04], [0.0, 0.02]])
    monkeypatch.setattr(learner, "smoothing_noise", lambda like: noise)
    with torch.no_grad():
        y = learner.critic_targets(batch)
        s_next = batch.next_obs[0]
        a_next = (actor_action(agent.population, 1, s_next) + noise).clamp(-MAX_A, MAX_A)  # target = individual 1
        q = torch.min(q_value(learner.critic_target, 0, s_next, a_next), q_value(learner.critic_target, 1, s_next,
                                                                                  a_next))
    torch.testing.assert_close(y[0], batch.rew[0] + GAMMA * batch.not_done[0] * q, rtol=1e-5, atol=1e-6)


def test_gradient_actor_loss_and_rdr_against_the_population_by_hand(monkeypatch) -> None:
    """-mean Q1(s, pi_i(s)) + beta mean_b <phi_i(s_b), sum_{k != i} sg phi_k(s_b)>, k over the population."""
    beta, slot = 0.5, 1
    agent = cem(beta=beta)
    learner = agent.learner
    learner.load(slot)
    with torch.no_grad():  # individual 0 already moved: its current parameters are what RDR must see
        agent.population.net.head.weight[0] += 0.3
    before = parameter_vectors(agent.population).clone()
    obs = torch.randn(1, 4, 2, generator=torch.Generator().manual_seed(2))
    batch = Batch(obs=obs, act=torch.zeros(1, 4, 2), rew=torch.zeros(1, 4), next_obs=obs, not_done=torch.ones(1, 4))
    monkeypatch.setattr(learner.actor_opt, "step", lambda: None)
    logs = learner.update_actors(batch)

    s = obs[0]
    actor_loss = -q_value(learner.critics, 0, s, actor_action(learner.actors, 0, s)).mean()
    others = sum(member_forward(agent.population.net, k, s)[1] for k in range(4) if k != slot)
    rdr = (member_forward(learner.actors.net, 0, s)[1] * others).sum(-1).mean()
    grads = torch.autograd.grad(actor_loss + beta * rdr, learner.actor_params)
    torch.testing.assert_close(logs["actor_loss"], actor_loss.detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(logs["rdr_loss"], rdr.detach(), rtol=1e-5, atol=1e-6)
    for p, g in zip(learner.actor_params, grads):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(parameter_vectors(agent.population), before, rtol=0, atol=0)


def test_a_generation_moves_the_first_n_grad_and_tells_what_was_evaluated(monkeypatch) -> None:
    agent = cem(beta=0.1)
    buffer = filled_buffer(40, seed=0, spec=NAV_SPEC, capacity=100)
    asked, told = [], []
    ask, tell = agent.es.ask, agent.es.tell
    monkeypatch.setattr(agent.es, "ask", lambda *a: asked.append(ask(*a)) or asked[-1])
    monkeypatch.setattr(agent.es, "tell", lambda x, f: told.append((x.copy(), f.copy())) or tell(x, f))
    first = parameter_vectors(agent.population).double().numpy()
    run_generation(agent, buffer)
    np.testing.assert_array_equal(told[0][0], first)  # generation 0 had no previous one: no gradient steps
    np.testing.assert_array_equal(told[0][1], np.arange(4.0))
    np.testing.assert_allclose(parameter_vectors(agent.mean_actor)[0].double().numpy(), agent.es.mean, rtol=1e-6,
                               atol=1e-7)
    # generation 1 was asked and its first 2 individuals moved by the 12 steps of generation 0
    evaluated = parameter_vectors(agent.population).double().numpy()
    moved = np.abs(evaluated - asked[0]).max(axis=1)
    assert (moved[:2] > 1e-4).all() and (moved[2:] < 1e-6).all()  # rows 2, 3 stay pure samples
    run_generation(agent, buffer)
    np.testing.assert_array_equal(told[1][0], evaluated)  # tell gets the post-gradient parameters


def test_step_accounting_in_the_training_loop(tmp_path: Path, monkeypatch) -> None:
    """Warm-up episodes are no fitness rollouts; every rollout step counts toward the budget, evaluation
    steps do not; gradient steps = the previous generation's steps; the budget may end mid-generation."""
    overrides = ["algo=cepg", "env=nav2d_v1", "env.max_episode_steps=10", "algo.hidden=[8]", "algo.batch_size=4",
                 "n_actors=4", "algo.n_grad=2", "budget=smoke", "budget.start_steps=30", "budget.total_steps=115",
                 "budget.eval_every=25", "budget.eval_episodes=1", "budget.final_window=50",
                 "budget.checkpoint_every=1000", "progress=false"]
    cfg = OmegaConf.to_object(compose_config(*overrides))
    n_actors, device = validate(cfg)
    trainer = Trainer(cfg, run_parts(cfg, n_actors, device), RunDirectory(tmp_path), identity_of(cfg, n_actors, "cpu"))
    agent = trainer.agent
    episodes, phases, calls = [], [], {"critic": 0, "actor": 0}
    end, phase = agent.on_episode_end, agent.gradient_phase
    critic_step, actor_step = agent.learner.critic_step, agent.learner.actor_step

    def on_episode_end(ret: float) -> None:
        episodes.append((trainer.progress.step, trainer.progress.episode_steps, agent.episode_acts))
        end(ret)

    def gradient_phase() -> dict:
        before = dict(calls)
        logs = phase()
        phases.append((agent.prev_steps, calls["critic"] - before["critic"], calls["actor"] - before["actor"]))
        return logs

    def count(key, step):
        def counted(buffer):
            calls[key] += 1
            return step(buffer)
        return counted

    monkeypatch.setattr(agent, "on_episode_end", on_episode_end)
    monkeypatch.setattr(agent, "gradient_phase", gradient_phase)
    monkeypatch.setattr(agent.learner, "critic_step", count("critic", critic_step))
    monkeypatch.setattr(agent.learner, "actor_step", count("actor", actor_step))
    trainer.train()

    assert all(length == 10 for _, length, _ in episodes)  # no goal reached: every episode is 10 steps
    assert [acts for step, _, acts in episodes if step <= 30] == [0, 0, 0]  # warm-up: random actions
    assert [acts for step, _, acts in episodes if step > 30] == [10] * 8  # two generations of 4 rollouts
    assert phases == [(40, 40, 80), (40, 40, 80)]  # per gradient actor: 40 // 2 critic, 40 actor steps
    assert agent.es.generation == 2
    # the budget ended 5 steps into generation 2; the 4 evaluations (10 steps each) never counted
    assert trainer.progress.step == trainer.buffer.size == 115
    assert (agent.fitness, agent.episode_acts, agent.gen_steps) == ([], 5, 5)
    assert len(trainer.eval_rows) == 4


# ----- RDR gating and state ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["cmaes", "cepg"])
def test_beta_zero_never_calls_the_regulariser(name: str, monkeypatch) -> None:
    monkeypatch.setattr(evolutionary, "distinguishability", explode)
    buffer = filled_buffer(40, seed=0, spec=NAV_SPEC, capacity=100)
    agent = cem(name, beta=0.0)
    for _ in range(2):
        run_generation(agent, buffer)
    assert agent.logs["actor_loss"].isfinite() and "rdr_loss" not in agent.logs
    with pytest.raises(AssertionError, match="regulariser"):  # the patch is where the agent calls it
        run_generation(cem(name, beta=0.1), buffer)  # its end runs generation 1's gradient phase


@pytest.mark.parametrize("name", ["cmaes", "cepg"])
def test_state_dict_round_trip_continues_identically(name: str) -> None:
    env = make_env("RDR/Nav2D-v1", 0, max_episode_steps=5)
    agent, buffer = cem(name, beta=0.1), ReplayBuffer(2, 2, 200, CPU)
    drive(agent, env, buffer, 30)  # generation 0 and half of generation 1 (4 episodes of 5 steps each)
    saved, saved_buffer, torch_rng = roundtrip(agent.state_dict()), copy.deepcopy(buffer), torch.get_rng_state()
    first = drive(agent, env, buffer, 25)  # crosses the end of generation 1: tell, ask, gradient phase

    other = cem(name, beta=0.1, seed=7)
    other.load_state_dict(saved)
    torch.set_rng_state(torch_rng)
    second = drive(other, env, saved_buffer, 25)
    assert agent.es.generation == other.es.generation == 2
    np.testing.assert_array_equal(np.array(first), np.array(second))
    assert_states_equal(agent.state_dict(), other.state_dict())


# ----- configuration and end-to-end runs -----------------------------------------------------------------
@pytest.mark.parametrize("name", ["cmaes", "cepg"])
def test_config_composes(name: str) -> None:
    cfg = OmegaConf.to_object(compose_config(f"algo={name}", "algo.es.sigma_init=0.01", "algo.n_grad=3"))
    cls, config_class = AGENTS[name]
    assert agent_class(name) is cls and isinstance(cfg.algo, config_class)
    assert cfg.algo.default_actors == 10 and cfg.algo.n_grad == 3 and cfg.algo.es.sigma_init == 0.01
    assert cfg.algo.batch_size == 256 and cfg.algo.actor_lr == 1e-3


def test_n_grad_must_fit_the_population() -> None:
    assert "algo.n_grad=5: must lie in [1, 4]" in refused(CEPGConfig(name="cepg", n_grad=5), n_actors=4)
    assert "n_actors=1: cepg takes 2 or more actors" in refused(CEPGConfig(name="cepg"), n_actors=1)


@pytest.mark.parametrize("name", ["cmaes", "cepg"])
def test_smoke_run_through_launch(name: str, tmp_path: Path) -> None:
    """10-step episodes, so that generation 0 ends at step 200 and generation 1 gets gradient steps."""
    result = launch_run(tmp_path, f"algo={name}", *SMOKE, "env.max_episode_steps=10")
    assert result["status"] == "completed" and result["steps"] == 300 and math.isfinite(result["final_return"])
    assert {"generation", "fitness_mean", "critic_loss", "actor_loss", "rdr_loss"} <= train_columns(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cmaes", "cepg"])
def test_learns_nav2d_v1(name: str, tmp_path: Path) -> None:
    """An untrained actor scores about -2000 on 2DNav-v1 (uniform random actions: -1246 +- 320).
    A generation is 10 episodes of 1000 steps, so the budget holds the gradient-free generation 0 and
    three generations with gradient steps."""
    result = launch_run(tmp_path, f"algo={name}", "env=nav2d_v1", "budget.total_steps=41000",
                    "budget.start_steps=1000", "budget.eval_every=1000", "budget.final_window=5000",
                    "budget.eval_episodes=1", "algo.hidden=[64,64]", "algo.batch_size=128", "threads=1",
                    timeout=7200)
    print(name, "final return", result["final_return"])
    assert result["final_return"] > -200

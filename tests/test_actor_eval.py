"""Every actor scored alone (rdr/recording/actor_eval.py), the evaluation rules, the critics' per-actor values, the unit
overlap, CCEP's partner gradient, TEEN's log N offset, and re-scoring a run in the analysis (analysis/rescoring.py).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import fields
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from helpers import NAV_SPEC, TINY, compose_config, make, q_value
from synthetic_runs import STEPS, write_run

import rdr.loop.train as train
import rdr.run.lifecycle as lifecycle
from analysis.cells import cell_identity, flat_identity
from analysis.cli import main
from analysis.figures import mechanism_curves
from analysis.rescoring import UNSCORED, rescore
from analysis.runs import load_runs
from rdr.algos import agent_class
from rdr.algos.teen import TEEN
from rdr.config.identity import ADDED_LATER, identity_of
from rdr.envs import make_env
from rdr.learning.regularizer import distinguishability, unit_metrics
from rdr.recording.actor_eval import evaluate_actors
from rdr.setup.build import env_spec, make_run_env
from rdr.setup.loading import load_agent

LEGACY = Path(__file__).resolve().parent / "data" / "legacy_runs"
TIMING = ["wall_time_s", "env_steps_per_s"]


class Alone:
    """Actor i of `agent` as a policy of its own: the action `actor_outputs` gives it on the one state."""

    def __init__(self, agent, i: int) -> None:
        self.agent, self.i = agent, i

    def eval_act(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            actions, _ = self.agent.actor_outputs(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))
        return actions[self.i, 0].numpy()


def rows(path: Path) -> list[dict[str, str]]:
    with open(path / "eval.csv", newline="") as f:
        return list(csv.DictReader(f))


# ----- one real run with and without the per-actor evaluation ----------------------------------------------
def test_actor_returns_leave_the_run_unchanged_equal_direct_evaluations_and_rescore(tmp_path):
    """Random goals per episode (each episode differs); evaluations at steps 100 and 200, both in the final window."""
    overrides = [*TINY, "env.task_mode=per_episode", "budget.eval_episodes=3", "budget.total_steps=200",
                 "budget.final_window=200", "trajectory_starts=0"]
    on, off = tmp_path / "on" / "run", tmp_path / "off" / "run"  # one experiment (a runtime key differs): two roots
    final_on = lifecycle.run(compose_config(*overrides), on)
    final_off = lifecycle.run(compose_config(*overrides, "actor_eval_episodes=0"), off)
    assert final_on == final_off  # bit for bit
    with_actors, without = pd.read_csv(on / "eval.csv"), pd.read_csv(off / "eval.csv")
    assert "actor1_return_mean" not in without.columns
    common = [c for c in without.columns if c not in TIMING]
    pd.testing.assert_frame_equal(with_actors[common], without[common])
    pd.testing.assert_frame_equal(pd.read_csv(on / "train.csv"), pd.read_csv(off / "train.csv"))
    result = json.loads((on / "result.json").read_text())
    assert "actor_eval_episodes" not in result["identity"]  # a runtime key

    # The last evaluation's per-actor returns are those of each saved actor evaluated on its own.
    cfg, agent = load_agent(on)
    last = rows(on)[-1]
    assert last["actor_episodes"] == "3.0"
    for i in range(2):
        direct = train.evaluate(Alone(agent, i), make_run_env(cfg, cfg.seed + 100), 3, cfg.seed + 100)
        assert [float(last[f"actor{i}_return_{e}"]) for e in range(3)] == direct
        assert float(last[f"actor{i}_return_mean"]) == np.mean(direct)
    assert len({last[f"return_{e}"] for e in range(3)}) == 3  # the episodes differ

    # Re-scored by the analysis: the recorded values, read by hand.
    window = rows(on)
    best = [float(r[f"actor{int(np.argmax([float(r['actor0_q']), float(r['actor1_q'])]))}_return_mean"])
            for r in window]
    mean = [np.mean([float(r["actor0_return_mean"]), float(r["actor1_return_mean"])]) for r in window]
    runs = load_runs([on])
    (best_critic,) = rescore(runs, "best_critic").runs
    assert best_critic.final_return == pytest.approx(np.mean(best), rel=1e-12)
    assert rescore(runs, "actor_mean").runs[0].final_return == pytest.approx(np.mean(mean), rel=1e-12)
    assert rescore(runs, "rule").runs[0].final_return == final_on
    (unscored,) = rescore(load_runs([off]), "best_critic").runs
    assert unscored.status == UNSCORED and unscored.final_return is None


def test_evaluate_actors_plays_the_rules_episodes_on_each_actors_own_env():
    """Actor 0 reaches the goal in 3 steps, the others are truncated at 40: the actors' episodes end apart."""
    def env():
        return make_env("RDR/Nav2D-v1", 100, max_episode_steps=40)

    agent = make("darc", 3, spec=env_spec(env()))
    with torch.no_grad():  # actor 0: the constant step (0.25, 0.25) / 3, from (0, 0) to the goal (0.25, 0.25)
        agent.actors.net.head.weight[0].zero_()
        agent.actors.net.head.bias[0].fill_(math.atanh(0.25 / 3 / 0.1))

    together = evaluate_actors(agent, [env() for _ in range(3)], 2, seed=100)
    for i in range(3):
        assert list(together[i]) == train.evaluate(Alone(agent, i), env(), 2, seed=100)
    assert together[0, 0] > -0.5 > together[1:, 0].max()  # 3 steps of about -0.1 each, against 40 steps


# ----- the rules, and the values they and the analysis use ------------------------------------------------
def hand_built_teen() -> TEEN:
    """Constant actions a_k per member; every critic m is Q_m(s, a) = 10 max(a_1, 0) + b_m, with b = (0, 2, 1)
    for the Q_k1 and (9, -9, 0) for the Q_k2. a_1 = 0.1 tanh(0.5, -0.2, 1.5) = (0.046, -0.020, 0.091), so
    Q_k1(s, a_k) = (0.46, 2, 1.91): member 1 is its own critic's best; the mean of all six critics,
    10 max(a_1, 0) + 0.5, is highest for member 2."""
    agent = make("teen", 3, spec=NAV_SPEC)
    with torch.no_grad():
        agent.actors.net.head.weight.zero_()
        agent.actors.net.head.bias.copy_(torch.tensor([[[0.5, -1.0]], [[-0.2, 0.3]], [[1.5, 0.1]]]))
        for layer in (*agent.critics.net.hidden, agent.critics.net.head):
            layer.weight.zero_()
            layer.bias.zero_()
        agent.critics.net.hidden[0].weight[:, 2, 0] = 1.0  # hidden unit 0 = max(a_1, 0) (inputs: s_1, s_2, a_1, a_2)
        agent.critics.net.head.weight[:, 0, 0] = 10.0
        agent.critics.net.head.bias[:, 0, 0] = torch.tensor([0.0, 2.0, 1.0, 9.0, -9.0, 0.0])
    return agent


def test_teen_eval_rules_pick_what_they_say():
    obs = np.array([0.1, -0.2], dtype=np.float32)
    actions = 0.1 * np.tanh(np.array([[0.5, -1.0], [-0.2, 0.3], [1.5, 0.1]], dtype=np.float32))
    agent = hand_built_teen()
    np.testing.assert_allclose(agent.eval_act(obs), actions.mean(axis=0), rtol=1e-6)
    for rule, member in (("argmax_q", 1), ("argmax_mean_q", 2)):
        agent.cfg.eval_rule = rule
        np.testing.assert_allclose(agent.eval_act(obs), actions[member], rtol=1e-6)


def test_ccep_eval_rules_pick_what_they_say():
    agent = make("ccep", 5, spec=NAV_SPEC)
    obs = torch.tensor([[0.3, -0.4]])
    with torch.no_grad():
        actions, _ = agent.actors(obs)
        q1, q2 = (agent.critics(obs.expand(5, -1), actions[:, 0]) * agent.head_sign).unbind(0)
    best = int(torch.min(q1, q2).argmax())
    assert best != 0  # the two rules differ here
    np.testing.assert_array_equal(agent.eval_act(obs[0].numpy()), actions[0, 0].numpy())
    agent.cfg.eval_rule = "argmax_q"
    np.testing.assert_array_equal(agent.eval_act(obs[0].numpy()), actions[best, 0].numpy())


def test_a_rule_that_plays_one_actor_is_that_actors_recorded_return():
    """CCEP's context0 rule is actor 0 alone: its evaluation equals the per-actor columns of actor 0, exactly."""
    def env():
        return make_env("RDR/Nav2D-v1", 100, max_episode_steps=30, task_mode="per_episode")

    agent = make("ccep", 3, spec=env_spec(env()))
    assert train.evaluate(agent, env(), 3, seed=100) == list(evaluate_actors(agent, [env() for _ in range(3)], 3,
                                                                              seed=100)[0])


@pytest.mark.parametrize("method", ["darc", "teen", "ccep", "cmaes", "serda"])
def test_actor_values_are_each_actors_critic_by_hand(method):
    """DARC: critic i; TEEN: Q_k1 = critic k; CCEP: min(Q1, -head2) of its one critic; CMAES: the shared Q1;
    SER-DA: its base's (DARC's critic i), the diagnostics it hands on."""
    agent = make(method, 4 if method == "cmaes" else 3, spec=NAV_SPEC)
    obs = torch.randn(6, 2, generator=torch.Generator().manual_seed(3))
    actions, _ = agent.diagnostics.actor_outputs(obs)
    critics = (agent.learner if method == "cmaes" else agent.base if method == "serda" else agent).critics
    expected = []
    for i, a in enumerate(actions):
        if method == "ccep":
            expected.append(torch.min(q_value(critics, 0, obs, a), -q_value(critics, 1, obs, a)))
        else:
            expected.append(q_value(critics, 0 if method == "cmaes" else i, obs, a))
    torch.testing.assert_close(agent.diagnostics.actor_values(obs), torch.stack(expected), rtol=1e-5, atol=1e-6)


# ----- the unit overlap -------------------------------------------------------------------------------------
def test_unit_overlap_and_dead_units_by_hand():
    """10 states, 4 units. Actor 0: unit 0 positive on 5 states, unit 1 on 1 (10%: not more, so not active),
    unit 3 on all; actor 1: unit 1 on 3, unit 3 on 2. Active: {0, 3} and {1, 3}; used by some actor: 0, 1, 3;
    by both: 3. Dead (zero everywhere): actor 0 unit 2, actor 1 units 0 and 2."""
    layer = torch.zeros(2, 10, 4)
    layer[0, :5, 0], layer[0, :1, 1], layer[0, :, 3] = 1.0, 2.0, 0.5
    layer[1, :3, 1], layer[1, 4:6, 3] = 1.0, 3.0
    disjoint = torch.zeros(2, 10, 3)
    disjoint[0, :, 0], disjoint[1, :, 1] = 1.0, 1.0
    metrics = unit_metrics([layer, disjoint])
    assert metrics["unit_overlap_l1"] == pytest.approx(1 / 3)
    assert metrics["dead_frac_l1"] == pytest.approx((1 / 4 + 2 / 4) / 2)
    assert metrics["unit_overlap_l2"] == 0.0 == metrics["unit_overlap"]
    assert metrics["dead_frac_l2"] == pytest.approx(2 / 3)
    assert math.isnan(unit_metrics([layer[:1]])["unit_overlap"])  # one actor: nothing to overlap with


def test_the_agents_diversity_reports_each_layer():
    agent = make("ccep", 3, spec=NAV_SPEC, hidden=[8, 8])
    metrics = agent.diagnostics.diversity(torch.randn(32, 2, generator=torch.Generator().manual_seed(0)))
    layers = agent.diagnostics.actor_layers(torch.zeros(1, 2))
    assert [h.shape for h in layers] == [(3, 1, 8), (3, 1, 8)]
    assert {"unit_overlap_l1", "unit_overlap_l2", "dead_frac_l2"} <= set(metrics)
    assert metrics["dead_frac_l2"] == pytest.approx(metrics["dead_frac"])  # phi is the last layer


# ----- CCEP's partner gradient, TEEN's log N -----------------------------------------------------------------
def test_ccep_partner_gradient_is_exactly_twice_the_stop_gradient_on_the_shared_network():
    obs = torch.randn(16, 2, generator=torch.Generator().manual_seed(1))
    grads = {}
    for literal in (False, True):
        agent = make("ccep", 5, spec=NAV_SPEC, partner_gradient=literal)
        _, phi = agent.actors(obs)
        loss = agent.rdr_loss(None, phi).sum()
        representation = [p for layer in agent.actors.net.net.hidden for p in layer.parameters()]
        grads[literal] = torch.cat([g.flatten() for g in torch.autograd.grad(loss, representation)])
    torch.testing.assert_close(grads[True], 2.0 * grads[False], rtol=1e-5, atol=1e-8)
    assert torch.nn.functional.cosine_similarity(grads[True], grads[False], dim=0) > 1 - 1e-6
    with pytest.raises(ValueError, match="shared batch"):
        distinguishability(phi, others=phi, partner_gradient=True)


def test_teen_log_n_offset_adds_exactly_log_n_to_the_bonus():
    obs = torch.randn(3, 4, 2, generator=torch.Generator().manual_seed(2))
    act = torch.randn(3, 4, 2, generator=torch.Generator().manual_seed(3))
    plain = make("teen", 3, spec=NAV_SPEC).diversity_bonus(obs, act)
    offset = make("teen", 3, spec=NAV_SPEC, log_n_offset=True).diversity_bonus(obs, act)
    torch.testing.assert_close(offset, plain + math.log(3), rtol=0, atol=1e-6)
    assert (plain <= 0).all() and (offset > 0).any()


# ----- identity and the analysis' reading of it ---------------------------------------------------------------
def test_later_algo_keys_leave_the_identity_at_their_old_values():
    for key, added in ADDED_LATER.items():  # the config classes declare the table's values as their defaults
        for algo, value in (added.absent_means.items() if added.per_algo else ()):
            defaults = {f.name: f.default for f in fields(agent_class(algo).config_class)}
            assert defaults[key.removeprefix("algo.")] == value, (algo, key)
    default = identity_of(lifecycle.to_config(compose_config(*TINY, "algo=teen")), 5)
    assert not {"eval_rule", "log_n_offset"} & set(default["algo"])
    chosen = identity_of(lifecycle.to_config(compose_config(*TINY, "algo=teen", "algo.eval_rule=argmax_q")), 5)
    assert chosen["algo"]["eval_rule"] == "argmax_q"
    cell = cell_identity(flat_identity(default))
    assert cell["algo.eval_rule"] == "mean_action" and cell["algo.log_n_offset"] is False
    assert cell_identity(flat_identity(chosen))["algo.eval_rule"] == "argmax_q"


def test_ccep_runs_with_and_without_the_partner_gradient_are_never_one_cell(tmp_path, capsys):
    root = tmp_path / "runs"
    for seed in range(2):
        write_run(root, "ccep", "hopper", 0.001, seed, final=-1.0)  # CCEP is a Table I method
        write_run(root, "ccep", "hopper", 0.001, seed, final=-2.0, identity={"algo.partner_gradient": True})
    assert main(["summary", str(root), "--by", "algo", "--format", "csv"]) == 0
    frame = pd.read_csv(io.StringIO(capsys.readouterr().out))
    assert dict(zip(frame["algo.partner_gradient"], frame["mean"])) == {False: -1.0, True: -2.0}
    assert main(["table", "1", str(root)]) == 1
    err = capsys.readouterr().err
    assert "algo.partner_gradient: True (2 runs" in err and "; False (2 runs" in err


def test_rescoring_by_hand_ties_to_the_first_actor_and_a_gap_in_the_final_window_is_unscored(tmp_path):
    """Final window: steps 800, 900, 1000. Actor 0 returns 1, actor 1 returns 3; their critics tie at 800
    (actor 0 is taken), then prefer actor 1. best_critic: (1 + 3 + 3) / 3; actor_mean: 2."""
    q1 = np.where(STEPS >= 900, 0.9, 0.5)
    columns = {"actor0_return_mean": 1.0, "actor1_return_mean": 3.0, "actor0_q": 0.5, "actor1_q": q1}
    write_run(tmp_path / "a", "darc", "nav2d_v1", 0.0, 0, final=-5.0, columns=columns)
    write_run(tmp_path / "b", "darc", "nav2d_v1", 0.0, 0, final=-5.0,
              columns={**columns, "actor1_q": np.where(STEPS == 900, np.nan, q1)})  # not scored at step 900
    runs = load_runs([tmp_path / "a"])
    assert rescore(runs, "best_critic").runs[0].final_return == pytest.approx(7 / 3)
    assert rescore(runs, "actor_mean").runs[0].final_return == pytest.approx(2.0)
    assert rescore(runs, "rule").runs[0].final_return == pytest.approx(-5.0)
    gap = rescore(load_runs([tmp_path / "b"]), "best_critic")
    assert gap.runs[0].status == UNSCORED
    assert gap.warnings[-1].startswith("1 completed run lacks the per-actor evaluations")


def test_the_mechanism_figure_shows_each_layers_overlap_baseline_against_rdr(tmp_path, capsys):
    root = tmp_path / "runs"
    for beta, overlap in ((0.0, 0.25), (0.001, 0.0)):
        for seed in range(2):
            write_run(root, "darc", "nav2d_v2", beta, seed, final=-8.0,
                      columns={"unit_overlap_l1": 0.7, "unit_overlap_l2": overlap, "unit_overlap": overlap})
    write_run(tmp_path / "old", "darc", "nav2d_v2", 0.0, 0, final=-8.0)  # before the overlap was logged
    fig = mechanism_curves(load_runs([root]).runs, beta=0.001)
    axes = fig.get_axes()
    assert [ax.get_title().split(": ")[1] for ax in axes] == ["phi cosine", "dead units (phi)",
                                                              "unit overlap, layer 1", "unit overlap, layer 2"]
    assert {line.get_label(): set(line.get_ydata()) for line in axes[3].lines} == {"DARC": {0.25}, "Ours+DARC": {0.0}}
    assert main(["figure", "diversity", str(tmp_path / "old"), "--out", str(tmp_path / "fig")]) == 0
    assert "no diversity_unit_overlap figure" in capsys.readouterr().err
    assert not (tmp_path / "fig" / "diversity_mechanism.png").exists()
    assert (tmp_path / "fig" / "diversity_phi_cosine.png").exists()


def test_runs_written_before_the_actors_were_scored_are_read_and_shown_as_unscored(capsys):
    runs = load_runs([LEGACY])
    rescored = {run.algo: run for run in rescore(runs, "best_critic").runs}
    for algo, run in rescored.items():
        if run.n_actors > 1:
            assert run.status == UNSCORED and run.final_return is None, algo
        else:  # one actor: the rule is that actor, under every policy
            assert run.final_return == {r.algo: r for r in runs.runs}[algo].final_return
    assert main(["summary", str(LEGACY), "--policy", "best_critic", "--format", "csv"]) == 0
    out, err = capsys.readouterr()
    assert "policy scored: the best actor by its critic" in err and "left out as 'unscored'" in err
    assert set(pd.read_csv(io.StringIO(out))["algo"]) == {"td3", "sac"}

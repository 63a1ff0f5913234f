"""Every key of every algorithm's config is checked before any directory exists, in one place: the `checks` hook
of its config class, which rdr.setup.validation.validate calls (bool keys: the schema's type, when a launch composes the
config: checked here by composing it).

A key added to a config later makes `test_every_key_of_every_algorithm_refuses_a_bad_value` fail until it has a
check there and a bad value in BAD below."""

import dataclasses
import functools
import math
import subprocess
import sys

import pytest
from helpers import ROOT, SMOKE, compose_config, refused
from hydra.errors import ConfigCompositionException

from rdr.algos import REGISTRY

# One value of each key that no run can use, with the text its refusal must hold. Keys shared by every
# algorithm come first.
BAD = {
    "name": ("bogus", "algo.name='bogus': this config is "),
    "default_actors": (0, "algo.default_actors=0: "),
    "hidden": ([64, 0], "algo.hidden=[64, 0]: needs at least one positive layer width"),
    "actor_lr": (0.0, "algo.actor_lr=0.0: must be positive"),
    "critic_lr": (-1e-3, "algo.critic_lr=-0.001: must be positive"),
    "gamma": (1.5, "algo.gamma=1.5: must lie in (0, 1]"),
    "tau": (0.0, "algo.tau=0.0: must lie in (0, 1]"),
    "batch_size": (0, "algo.batch_size=0: must be positive"),
    "buffer_size": (0, "algo.buffer_size=0: must be positive"),
    "policy_freq": (0, "algo.policy_freq=0: must be positive"),
    "expl_noise": (-0.1, "algo.expl_noise=-0.1: must be >= 0"),
    "policy_noise": (-0.2, "algo.policy_noise=-0.2: must be >= 0"),
    "noise_clip": (-0.5, "algo.noise_clip=-0.5: must be >= 0"),
    # sac
    "alpha_lr": (0.0, "algo.alpha_lr=0.0: must be positive"),
    "init_alpha": (0.0, "algo.init_alpha=0.0: must be positive"),
    "autotune": ("maybe", "autotune"),
    "log_std_min": (3.0, "algo.log_std_max=2.0: must be above algo.log_std_min=3.0"),
    "log_std_max": (-6.0, "algo.log_std_max=-6.0: must be above algo.log_std_min=-5.0"),
    # darc
    "nu": (7.5, "algo.nu=7.5: must lie in [0, 1]"),
    "reg": (-0.1, "algo.reg=-0.1: must be >= 0"),
    # gd3
    "activation": ("bogus", "algo.activation='bogus': choose one of ['exponential', 'poly', 'relu', 'tanh']"),
    "act_beta": (0.0, "algo.act_beta=0.0: must be positive"),
    "act_alpha": (0.0, "algo.act_alpha=0.0: must be positive"),
    "root": (0.0, "algo.root=0.0: must be positive"),
    "bias": (math.inf, "algo.bias=inf: must be a finite number"),
    "noise_samples": (0, "algo.noise_samples=0: must be positive"),
    "importance_sampling": ("maybe", "importance_sampling"),
    # serda (over darc)
    "base": ("cal", "algo.base='cal': choose one of ['darc', 'gd3', 'tddr']"),
    "base_params": ({"nu": 7.5}, "algo.base_params.nu=7.5: must lie in [0, 1]"),
    "base_task_params": ({"darc": {"nu": 7.5}}, "algo.base_task_params.darc.nu=7.5: must lie in [0, 1]"),
    "clusters": (0, "algo.clusters=0: must be positive"),
    "refit_every": (0, "algo.refit_every=0: must be positive"),
    "fit_subsample": (0, "algo.fit_subsample=0: must be positive"),
    "kmeans_batch": (0, "algo.kmeans_batch=0: must be positive"),
    "kmeans_iters": (0, "algo.kmeans_iters=0: must be positive"),
    "js_every": (0, "algo.js_every=0: must be positive"),
    "js_samples": (0, "algo.js_samples=0: must be positive"),
    "js_bins": (1, "algo.js_bins=1: must be >= 2"),
    "temperature": (0.0, "algo.temperature=0.0: must be positive"),
    "rho": (1.5, "algo.rho=1.5: must lie in [0, 1]"),
    # cal, cal_reference
    "cal_beta": (-0.1, "algo.cal_beta=-0.1: must lie in [0, 1]"),
    "pure_al": ("maybe", "pure_al"),
    "orthogonal_init": ("maybe", "orthogonal_init"),
    # teen
    "teen_variant": ("bogus", "algo.teen_variant='bogus': choose one of ['full', 'no_disc']"),
    "alpha": (-0.1, "algo.alpha=-0.1: must be >= 0"),
    "disc_lr": (0.0, "algo.disc_lr=0.0: must be positive"),
    "log_n_offset": ("maybe", "log_n_offset"),
    # teen, ccep (each its own rules)
    "eval_rule": ("bogus", "algo.eval_rule='bogus': choose one of ['"),
    # ccep
    "partner_gradient": ("maybe", "partner_gradient"),
    # cmaes, cepg
    "n_grad": (11, "algo.n_grad=11: must lie in [1, 10] (n_actors), or null"),
    "es.sigma_init": (0.0, "algo.es.sigma_init=0.0: must be positive"),
    "es.step_size_init": (0.0, "algo.es.step_size_init=0.0: must be positive"),
    "es.damp": (-1.0, "algo.es.damp=-1.0: must be >= 0"),
    "es.damp_limit": (-1.0, "algo.es.damp_limit=-1.0: must be >= 0"),
    "es.damp_tau": (1.5, "algo.es.damp_tau=1.5: must lie in [0, 1]"),
    "es.antithetic": ("maybe", "antithetic"),
    "es.elitism": ("maybe", "elitism"),
}


def keys(node: type, prefix: str = "") -> list[str]:
    """Every key of a config class, dotted below nested dataclasses (algo.es.sigma_init)."""
    found = []
    for f in dataclasses.fields(node):
        kind = f.default_factory if f.default_factory is not dataclasses.MISSING else None
        if dataclasses.is_dataclass(kind):
            found += keys(kind, f"{prefix}{f.name}.")
        else:
            found.append(f"{prefix}{f.name}")
    return found


CASES = [(name, key) for name, agent in sorted(REGISTRY.items()) for key in keys(agent.config_class)]


def with_value(algo, key: str, value):
    """The algorithm config `algo` with one (dotted) key set to `value`."""
    *parents, leaf = key.split(".")
    setattr(functools.reduce(getattr, parents, algo), leaf, value)
    return algo


@pytest.mark.parametrize(("name", "key"), CASES, ids=[f"{n}-{k}" for n, k in CASES])
def test_every_key_of_every_algorithm_refuses_a_bad_value(name, key, tmp_path):
    assert key in BAD, (f"algo={name} has a key algo.{key} without a bad value here: give it a check in its "
                        "config's `checks` hook, then a value here that the check refuses")
    value, says = BAD[key]
    algo = REGISTRY[name].config_class(name=name)
    *parents, leaf = key.split(".")
    node = functools.reduce(getattr, parents, algo)
    if isinstance(getattr(node, leaf), bool):  # the schema's type checks it, when Hydra composes the config
        with pytest.raises(ConfigCompositionException) as err:
            compose_config(*SMOKE, f"algo={name}", f"algo.{key}={value}")
        assert says in str(err.value) and "must be true or false" in str(err.value)  # the key's one message
        return
    assert says in refused(with_value(algo, key, value), run_root=str(tmp_path))
    assert not list(tmp_path.iterdir())


def test_a_sweep_with_bad_algorithm_keys_is_refused_as_a_whole_and_creates_nothing(tmp_path):
    """Three cases that once got through: the first raised a plain ValueError, the second left a run directory
    with result.json saying failed, the third was accepted."""
    grids = "[{algo:gd3,algo.activation:bogus},{algo:teen,algo.teen_variant:bogus},{algo:darc,algo.nu:7.5}]"
    done = subprocess.run([sys.executable, "launch.py", "-m", *SMOKE, f"run_root={tmp_path}", "progress=false",
                           f"hydra.sweeper.grids={grids}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr[-2000:]
    assert "3 of 3 jobs of this sweep are invalid; nothing was run" in done.stderr
    for says in ("algo.activation='bogus': choose one of", "algo.teen_variant='bogus': choose one of",
                 "algo.nu=7.5: must lie in [0, 1]"):
        assert says in done.stderr
    assert "Traceback" not in done.stderr
    assert not list(tmp_path.iterdir())

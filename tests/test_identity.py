"""rdr/config/identity.py, the one owner of "two runs are the same experiment": the identity of a config, the keys added
later, the comparison with a stored identity, and the one flatten that validation, tracking and analysis use."""

import functools

import pytest
from helpers import TINY, compose_config
from omegaconf import OmegaConf

from analysis.cells import cell_identity, flat_identity
from rdr.config.identity import (
    ADDED_LATER,
    RUNTIME_KEYS,
    RunDirectoryConflict,
    check_same_experiment,
    flatten,
    identity_of,
    identity_sha256,
)
from rdr.recording import tracking


@functools.cache
def composed(*overrides: str):
    return compose_config(*TINY, *overrides)


def config(*overrides: str):
    return OmegaConf.to_object(composed(*overrides))


def test_the_identity_leaves_out_runtime_keys_and_added_keys_at_the_value_older_runs_had():
    plain = identity_of(config(), 2)
    assert not {key for key in RUNTIME_KEYS if "." not in key} & set(plain)
    assert "checkpoint_every" not in plain["budget"] and "log_every" not in plain["budget"]
    assert set(ADDED_LATER) == {"compile", "device_type", "algo.eval_rule", "algo.log_n_offset",
                                "algo.partner_gradient"}
    assert not {"compile", "device_type"} & set(plain)
    assert plain["n_actors"] == 2
    changed = identity_of(config("compile=true"), 2, "cuda")
    assert changed == {**plain, "compile": True, "device_type": "cuda"}
    assert identity_sha256(changed) != identity_sha256(plain)
    assert identity_sha256(dict(reversed(plain.items()))) == identity_sha256(plain)  # key order does not matter


def test_a_stored_identity_is_compared_without_the_keys_made_runtime_only_since():
    requested = identity_of(config(), 2)
    older = {**requested, "budget": {**requested["budget"], "checkpoint_every": 40000, "log_every": 7},
             "compile": False}
    check_same_experiment("runs/x", older, requested)  # the same experiment: no error
    with pytest.raises(RunDirectoryConflict, match=r"(?s)runs/x already holds a run of another configuration.*"
                                                   r"  beta: stored 0.5, requested 0.001\n"):
        check_same_experiment("runs/x", {**older, "beta": 0.5}, requested)
    with pytest.raises(RunDirectoryConflict, match="runs/x holds a run trained on cuda; this launch would continue "
                                                   "it on cpu"):
        check_same_experiment("runs/x", {**older, "device_type": "cuda"}, requested)


TREE = {"algo": {"name": "darc", "hidden": [8, 8]}, "env": {"kwargs": {}}, "beta": 0.001, "grid": [{"a": 1}]}


def test_one_flatten_gives_each_caller_the_form_it_stores_or_compares():
    assert flatten(TREE) == {"algo.name": "darc", "algo.hidden": [8, 8], "env.kwargs": {}, "beta": 0.001,
                             "grid": [{"a": 1}]}
    # validation checks every number, so lists are split into their items
    assert flatten(TREE, index_lists=True) == {"algo.name": "darc", "algo.hidden[0]": 8, "algo.hidden[1]": 8,
                                               "env.kwargs": {}, "beta": 0.001, "grid[0].a": 1}
    # MLflow params (flat strings, as runs logged before the change hold them): an empty mapping gives none
    assert tracking.mlflow_params(TREE) == {"algo.name": "darc", "algo.hidden": "[8, 8]", "beta": "0.001",
                                            "grid": "[{'a': 1}]"}
    # analysis cell keys: hashable values, the empty mapping kept as a key
    assert flat_identity(TREE) == {"algo.name": "darc", "algo.hidden": (8, 8), "env.kwargs": "{}", "beta": 0.001,
                                   "grid": ('{"a": 1}',)}


def test_the_analysis_reads_the_identity_rules_rather_than_a_mirror_of_them():
    new = flat_identity(identity_of(config(), 2))
    older = {**new, "compile": False, "budget.checkpoint_every": 100, "logger.wandb.mode": "offline"}
    assert cell_identity(older) == cell_identity(new)
    assert cell_identity(new)["device_type"] == ADDED_LATER["device_type"].absent_means
    assert cell_identity({**new, "device_type": "cuda"}) != cell_identity(new)

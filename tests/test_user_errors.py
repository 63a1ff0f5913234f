"""A user's mistake on any command is a message of a few lines that names the key and the fix, with no Python
traceback and nothing created: misspelt keys (with or without + or ++), the structured configs' internal names,
values that do not resolve (a missing environment variable, an unknown resolver, a self-reference, a missing key),
through the real entry points: launch.py (a run, a sweep), python -m rdr.tune and python -m analysis."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from helpers import CONF, ROOT, compose_config
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.errors import ConfigCompositionException

from rdr.messages.wording import closest
from rdr.run import lifecycle
from rdr.setup.validation import ConfigError, task_config, validate

UNSET = "${oc.env:RDR_TEST_UNSET_VARIABLE}"  # the environment of every case below lacks it
EXPLICIT = "hydra.run.dir=explicit"  # a run directory named on the command line: it must not be left behind
DRY = "hydra.sweeper.dry_run=true"
TUNE = ["--study", "s", "--trials", "1", "--beta", "1e-4:1e-1", "budget=smoke"]

CASES = [  # (entry point, arguments, what the message must say)
    ("launch", ["bta=0.1"], "bta=0.1: no such key; did you mean beta"),
    ("launch", ["+bta=0.1", "++algo.nuu=0.2"], "algo.nuu=0.2: no such key; did you mean algo.nu, algo.tau or "
     "algo.name?\nbta=0.1: no such key; did you mean beta or algo.tau?\n  (keys are checked against the schema with or "
     "without + or ++; only env.kwargs takes new entries, each checked where it is read: a task checks its options)"),
    ("launch", ["-m", "seed=abc,1", DRY], "seed=abc: must be an integer"),
    ("launch", ["progress=maybe"], "progress=maybe: must be true or false"),
    ("launch", ["n_actors=two"], "n_actors=two: must be an integer or null"),
    ("launch", ["algo.hidden=64"], "algo.hidden=64: must be a list in brackets, e.g. algo.hidden=[256,256]"),
    ("launch", ["algo=darc_schema"], "algo=darc_schema: no such algo option; did you mean darc?"),
    ("launch", ["algo=darcc"], "algo=darcc: no such algo option; did you mean darc?\n  algo options: cal, "
     "cal_reference, ccep, cepg, cmaes, darc, gd3, sac, serda, td3, tddr, teen (--help describes each)"),
    ("launch", ["algo=DARC"], "algo=DARC: no such algo option; did you mean darc?"),
    ("launch", ["env=hoper"], "env=hoper: no such env option; did you mean hopper?\n  env options: ant_nav, "),
    ("launch", ["budget=smal"], "budget=smal: no such budget option; did you mean smoke?\n  budget options: "
     "demo, paper, short, smoke"),
    ("launch", ["launcher=slrm"], "launcher=slrm: no such launcher option; did you mean slurm?"),
    ("launch", ["logger=[csv,tensorbord]"], "logger=tensorbord: no such logger option; did you mean "
     "tensorboard?\n  logger options: csv, mlflow, tensorboard, wandb"),
    ("launch", ["-m", "experiment=tabel1", DRY], "experiment=tabel1: no such experiment option; did you mean "
     "table1, table2 or table3?"),
    ("launch", [f"seed={UNSET}", EXPLICIT], "the environment variable RDR_TEST_UNSET_VARIABLE is not set; set it, "
                                            "or give a default: ${oc.env:RDR_TEST_UNSET_VARIABLE,DEFAULT}"),
    ("launch", ["beta=${nosuch:1}"], "beta='${nosuch:1}': no resolver is named nosuch"),
    ("launch", ["sweep=${sweep}", EXPLICIT], "sweep='${sweep}': the value refers to itself"),
    ("launch", [f"hydra.run.dir={UNSET}"], f"hydra.run.dir='{UNSET}': the environment variable RDR_TEST_UNSET"),
    ("launch", ["-m", "beta=0,${nosuch:1}", DRY], "beta='${nosuch:1}': no resolver is named nosuch"),
    ("tune", [*TUNE, f"seed={UNSET}"], "the environment variable RDR_TEST_UNSET_VARIABLE is not set"),
    ("analysis", ["table", "1", "nothing"], "no run directories (directories holding result.json) under: nothing"),
]
COMMANDS = {"launch": [str(ROOT / "launch.py")], "tune": ["-m", "rdr.tune"], "analysis": ["-m", "analysis"]}


@pytest.mark.parametrize(("entry", "args", "says"), CASES, ids=[f"{c[0]} {' '.join(c[1])}" for c in CASES])
def test_a_user_error_is_a_short_message_naming_the_key_or_option_and_leaves_nothing(entry, args, says, tmp_path):
    run_root = [f"run_root={tmp_path / 'runs'}", "progress=false"] if entry != "analysis" else []
    env = {k: v for k, v in os.environ.items() if k not in ("RDR_TEST_UNSET_VARIABLE", "HYDRA_FULL_ERROR")}
    done = subprocess.run([sys.executable, *COMMANDS[entry], *args, *run_root], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    output = done.stdout + done.stderr
    assert done.returncode != 0 and says in output, output[-3000:]
    assert "Traceback" not in output and len(done.stderr.splitlines()) <= 25, output[-3000:]
    assert "HYDRA_FULL_ERROR" not in output and "Config search path" not in output, output[-3000:]
    assert output.count("_schema") == output.count("darc_schema") <= 1  # only the name the user typed
    assert not list(tmp_path.iterdir())  # no runs/, no explicit/, no outputs/ or multirun/ of Hydra's own


@pytest.mark.parametrize(("args", "full_error", "says"), [
    (["algo=darcc"], "1", "UnknownOptionError: algo=darcc"),  # asked for: the traceback of the refusal
    (["beta=[1,2"], None, "Set the environment variable HYDRA_FULL_ERROR=1"),  # an error nobody explained keeps it
])
def test_hydra_full_error_stays_for_what_asks_for_it(args, full_error, says, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"} | ({"HYDRA_FULL_ERROR": full_error}
                                                                             if full_error else {})
    done = subprocess.run([sys.executable, str(ROOT / "launch.py"), *args, f"run_root={tmp_path / 'runs'}"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode != 0 and says in done.stderr, done.stderr[-3000:]
    assert not list(tmp_path.iterdir())


# ----- which + stay legal, in-process (the compose API, as the tuner composes) --------------------------------
def test_entries_of_a_free_form_key_are_legal_and_checked_where_they_are_read():
    run = task_config(compose_config("+env.kwargs.goal=[0.1,0.1]", "budget=smoke"))
    assert run.env.kwargs == {"goal": [0.1, 0.1]}
    validate(run)  # 2DNav-v1 takes a goal
    with pytest.raises(ConfigError, match=r"speed=2 is not an option of RDR/Nav2D-v1 \(its options: goal, start"):
        validate(task_config(compose_config("+env.kwargs.speed=2", "budget=smoke")))
    with pytest.raises(ConfigCompositionException, match=r"env.kwargs has no entry goal yet; add one with "
                                                         r"\+env.kwargs.goal=\[0.1, 0.1\]"):
        compose_config("env.kwargs.goal=[0.1,0.1]")  # without +: Hydra's refusal, with the fix
    serda = task_config(compose_config("algo=serda", "+algo.base_params.nu=0.2", "budget=smoke"))
    assert serda.algo.base_params == {"nu": 0.2}  # SER-DA's base DARC has nu
    validate(serda)
    with pytest.raises(ConfigError, match=r"Key 'nuu' not in 'DARCConfig'"):
        validate(task_config(compose_config("algo=serda", "+algo.base_params.nuu=0.2", "budget=smoke")))


@pytest.mark.parametrize(("override", "says"), [
    ("+budget.total_step=1", "budget.total_step=1: no such key; did you mean budget.total_steps"),
    ("++seeds=1", "seeds=1: no such key; did you mean seed"),
    ("+env.kwarg.goal=1", "did you mean env.kwargs?"),
    ("+logger.nosuch=1", "logger.nosuch=1: no such key"),
    ("seed=???", "seed: has no value (???); give it one on the command line, seed=VALUE"),
    ("seed=${sed}", "seed='${sed}': it refers to sed, which is no key of the config; did you mean seed?"),
])
def test_a_key_the_schema_lacks_is_refused_with_or_without_plus(override, says):
    with pytest.raises(ConfigError) as refused:
        task_config(compose_config(override))
    assert says in str(refused.value)
    if "no such key" in says:  # and the message says what + is for
        assert "only env.kwargs takes new entries" in str(refused.value)


def test_closest_finds_a_key_by_its_whole_name_or_its_last_part():
    known = ["algo.nu", "algo.tau", "beta", "budget.total_steps", "seed"]
    assert closest("algo.nuu", known)[0] == "algo.nu"
    assert closest("nu", known) == ["algo.nu"]  # by its last part
    assert closest("total_step", known) == ["budget.total_steps"]
    assert closest("zzz", known) == []


def test_a_refusal_names_the_key_after_a_composition_left_hydras_config_without_an_output_dir(tmp_path):
    """As in a pytest-xdist worker after another test composed with the compose API (Hydra's runtime.output_dir
    is ??? there): the refusal, not a MissingMandatoryValue from looking up the directory Hydra made."""
    instance = HydraConfig.instance()
    previous = instance.cfg
    with initialize_config_dir(str(CONF), version_base="1.3"):
        instance.set_config(compose("config", return_hydra_config=True))
    try:
        assert lifecycle.hydra_run_dir() is None
        with pytest.raises(ConfigError, match="sweep='../x': must be one directory name"):
            lifecycle.run(compose_config("sweep=../x", f"run_root={tmp_path}"))
    finally:
        instance.cfg = previous
    assert not list(tmp_path.iterdir())

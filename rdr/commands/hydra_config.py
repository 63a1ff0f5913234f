"""Hydra's view of the config: puts the schemas of rdr.config.schema and of every registered algorithm in the
ConfigStore, and registers the resolvers that conf/config.yaml uses.

It lives apart from rdr.config.schema because it needs the algorithm registry, whose modules import rdr.config.schema
for their schemas: rdr.config.schema <- rdr.algos <- rdr.commands.hydra_config, with no cycle.
"""

from __future__ import annotations

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from rdr.algos import REGISTRY
from rdr.commands import hydra_errors
from rdr.config.confhelp import config_groups_help
from rdr.config.identity import unsegmented_keys
from rdr.config.schema import BudgetConfig, Config, cpu_count, default_threads, run_path
from rdr.setup.devices import local_jobs


def register() -> None:
    """Call once before Hydra composes (rdr/commands/launch.py does, at import)."""
    cs = ConfigStore.instance()
    cs.store(name="schema", node=Config)
    # In a group of their own, which no listing shows and no algo= or budget= choice reaches: conf/algo/NAME.yaml
    # names /schemas/algo/NAME@_here_ in its defaults, a budget /schemas/budget@_here_. The env node is typed by
    # Config itself.
    for name, agent_cls in REGISTRY.items():
        cs.store(group="schemas/algo", name=name, node=agent_cls.config_class)
    cs.store(group="schemas", name="budget", node=BudgetConfig)
    hydra_errors.install()  # a misspelt key or group option is refused naming the closest, not in Hydra's words
    OmegaConf.register_new_resolver("rdr_run_path", run_path, replace=True)
    OmegaConf.register_new_resolver("rdr_unsegmented_keys", unsegmented_keys, replace=True)
    OmegaConf.register_new_resolver("rdr_cpu_count", cpu_count, replace=True)
    OmegaConf.register_new_resolver("rdr_default_threads", default_threads, replace=True)
    OmegaConf.register_new_resolver("rdr_config_groups", config_groups_help, replace=True)
    OmegaConf.register_new_resolver("rdr_local_jobs", local_jobs, replace=True)

"""Every job's config of a sweep as Hydra's load_sweep_config composes it, composing once per config shape.

A full Hydra compose (the defaults tree, every yaml merged into the schemas) costs far more than the rest of a job's
check and plan, and Table I's 280 jobs have only 32 shapes: a shape is the choice of config groups (algo=darc
env=hopper); the other overrides (beta=0.001 seed=3) are values set on the composed config. So each shape is
composed once, and a job's config is a copy of its shape's with the job's values applied as hydra-core 1.3 applies
them (ConfigLoaderImpl._load_configuration_impl: the overrides, hydra.overrides.task and hydra.job.override_dirname).
A job whose overrides include a hydra.* key is composed in full: such a key may change what the groups are.
tests/test_plan.py checks that both ways give the same config.
"""

# No `from __future__ import annotations`, as in union_sweeper.py (Hydra's plugin scanner imports this module).
import copy
from typing import Any

from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, OmegaConf


class JobConfigs:
    """compose(job): the config Hydra would give the job `job` (its override lines) of the sweep `master`."""

    def __init__(self, config_loader: Any, master: DictConfig) -> None:
        self.loader, self.master = config_loader, master
        self.parser = OverridesParser.create(config_loader=config_loader)
        self.shapes: dict[tuple[str, ...], DictConfig] = {}

    def compose_in_full(self, job: list[str]) -> DictConfig:
        return self.loader.load_sweep_config(self.master, list(job))

    def compose(self, job: list[str]) -> DictConfig:
        overrides = self.parser.parse_overrides(list(job))
        if any(o.is_hydra_override() for o in overrides):
            return self.compose_in_full(job)
        # Hydra's own split (defaults_list.Overrides): a group choice unless its key is no group or its value a dict
        is_value = [isinstance(o.value(), dict) or not self.loader.repository.group_exists(o.key_or_group)
                    for o in overrides]
        values = [o for o, value in zip(overrides, is_value) if value]
        shape = tuple(o.input_line for o, value in zip(overrides, is_value) if not value)
        if shape not in self.shapes:
            self.shapes[shape] = self.compose_in_full(list(shape))
        cfg = copy.deepcopy(self.shapes[shape])
        ConfigLoaderImpl._apply_overrides_to_config(values, cfg)
        cfg.hydra.overrides.task = [o.input_line for o in overrides]
        naming = cfg.hydra.job.config.override_dirname
        cfg.hydra.job.override_dirname = get_overrides_dirname(
            overrides=overrides, kv_sep=naming.kv_sep, item_sep=naming.item_sep, exclude_keys=naming.exclude_keys)
        OmegaConf.copy_cache(from_config=self.master, to_config=cfg)
        return cfg

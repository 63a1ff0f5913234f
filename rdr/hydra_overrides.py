"""Hydra's refusal of an override of a key the config lacks ends in "To append to your config use +KEY=VALUE", and
following it gives a run without the key (+ adds a key that nothing reads; rdr.validation now refuses that too).
This puts rdr.validation's message in its place wherever Hydra composes a config (a launch, every job of a sweep,
the tuner, `analysis export`): the key, the closest known keys, and what + is for.

It wraps Hydra's ConfigLoaderImpl._apply_overrides_to_config, the one place where hydra-core 1.3 applies command-line
overrides; any other error of that function is left as Hydra words it.
"""

from __future__ import annotations

from hydra._internal.config_loader_impl import ConfigLoaderImpl
from hydra.core.override_parser.types import Override
from hydra.errors import ConfigCompositionException
from omegaconf import DictConfig, open_dict
from omegaconf.errors import ConfigAttributeError, ConfigKeyError

from rdr.validation import keys_of, unknown_keys


def install() -> None:
    """Wrap Hydra's override application once (rdr.hydra_config.register calls it)."""
    apply = ConfigLoaderImpl._apply_overrides_to_config
    if getattr(apply, "names_closest_keys", False):
        return

    def apply_naming_closest_keys(overrides: list[Override], cfg: DictConfig) -> None:
        try:
            apply(overrides, cfg)
        except ConfigCompositionException as err:
            cause = err.__cause__
            if not isinstance(cause, (ConfigAttributeError, ConfigKeyError)) or not cause.full_key:
                raise
            override = next((o for o in overrides if o.key_or_group == cause.full_key), None)
            if override is None or override.is_hydra_override():
                raise
            task = cfg.copy()
            with open_dict(task):
                task.pop("hydra", None)
            raise ConfigCompositionException(unknown_keys([(override.key_or_group, override.value())], keys_of(task))) \
                from None

    apply_naming_closest_keys.names_closest_keys = True
    ConfigLoaderImpl._apply_overrides_to_config = staticmethod(apply_naming_closest_keys)

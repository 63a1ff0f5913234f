"""Hydra's refusals of a user's choice, in the platform's words, wherever Hydra composes a config (a launch, every
job of a sweep, the tuner, `analysis export`):

- an override of a value the key's type refuses (seed=abc): the override and the schema's reason, as Hydra words it.
- an override of a key the config lacks: Hydra ends with "To append to your config use +KEY=VALUE", and following
  it gives a run without the key (+ adds a key that nothing reads; rdr.setup.validation refuses that too). In its place:
  the key, the closest known keys, and what + is for.
- an option a config group lacks (algo=darcc, env=hoper): Hydra prints its config search path. In its place: the
  group, the value, the closest options and all of them.

Both are ConfigErrors, so the launch ends on them as on any refusal the platform explains: the message alone, with
no hint to set HYDRA_FULL_ERROR (`report_explained`), which stays for errors nobody explained.

hydra-core 1.3 applies command-line overrides in one place (ConfigLoaderImpl._apply_overrides_to_config) and words
a missing config in one function (defaults_list.config_not_found_error); each is wrapped, and any other error of
theirs is left as Hydra words it.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any

from hydra._internal import defaults_list
from hydra._internal import utils as hydra_utils
from hydra._internal.config_loader_impl import ConfigLoaderImpl
from hydra.core.override_parser.types import Override
from hydra.errors import ConfigCompositionException, MissingConfigException
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ValidationError
from omegaconf.nodes import BooleanNode, FloatNode, IntegerNode, StringNode

from rdr.config.confhelp import GROUPS
from rdr.messages.wording import did_you_mean
from rdr.setup.validation import ConfigError, keys_of, unknown_keys


class UnknownKeyError(ConfigError, ConfigCompositionException):
    """An override of a key the config lacks."""


class BadValueError(ConfigError, ConfigCompositionException):
    """An override whose value the key's type refuses."""


class UnknownOptionError(MissingConfigException, ConfigError):
    """A config group choice that names no option of the group."""


def install() -> None:
    """Wrap Hydra's override application and its missing-config error once (rdr.commands.hydra_config.register calls
    it)."""
    apply = ConfigLoaderImpl._apply_overrides_to_config
    if getattr(apply, "names_closest_keys", False):
        return

    def apply_naming_closest_keys(overrides: list[Override], cfg: DictConfig) -> None:
        try:
            apply(overrides, cfg)
        except ConfigCompositionException as err:
            cause = err.__cause__
            key = getattr(cause, "full_key", None)
            override = next((o for o in overrides if key and o.key_or_group == key), None)
            if override is None or override.is_hydra_override():
                raise
            if isinstance(cause, ValidationError):  # seed=abc: the schema's type refuses the value
                raise BadValueError(f"{override.input_line}: {expected_type(cfg, key, cause)}") from None
            if not isinstance(cause, (ConfigAttributeError, ConfigKeyError)):
                raise
            task = cfg.copy()
            with open_dict(task):
                task.pop("hydra", None)
            raise UnknownKeyError(unknown_keys([(override.key_or_group, override.value())], keys_of(task))) from None

    apply_naming_closest_keys.names_closest_keys = True
    ConfigLoaderImpl._apply_overrides_to_config = staticmethod(apply_naming_closest_keys)

    not_found = defaults_list.config_not_found_error

    def option_not_found(repo: Any, tree: Any) -> None:
        element = tree.node  # algo=darcc: a GroupDefault; each item of logger=[csv,tb]: a ConfigDefault
        group, _, name = element.get_config_path().rpartition("/")
        options = repo.get_group_options(group) if group and not element.primary else None
        if not options:
            return not_found(repo=repo, tree=tree)
        raise UnknownOptionError(unknown_option(group, name, options), missing_cfg_file=element.get_config_path(),
                                 options=options)

    defaults_list.config_not_found_error = option_not_found


_EXPECTED = ((BooleanNode, "true or false"), (IntegerNode, "an integer"), (FloatNode, "a number"),
             (StringNode, "a string"))


def expected_type(cfg: DictConfig, key: str, cause: ValidationError) -> str:
    """What the schema's type of `key` takes, in words ("must be an integer"); OmegaConf's own text for a type
    without words here."""
    parent, _, leaf = key.rpartition(".")
    holder = OmegaConf.select(cfg, parent) if parent else cfg
    node = holder._get_node(leaf) if isinstance(holder, DictConfig) else None
    words = next((text for kind, text in _EXPECTED if isinstance(node, kind)), None)
    if isinstance(node, ListConfig):  # its value before this override as the example
        words = f"a list in brackets, e.g. {key}=[{','.join(map(str, node))}]"
    if words is None:
        return str(cause.msg).splitlines()[0]
    return f"must be {words}" + (" or null" if node._is_optional() else "")


def unknown_option(group: str, name: str, options: list[str]) -> str:
    """`algo=darcc: no such algo option; did you mean darc?` and the group's options. A group has few options:
    where none is as close as a key must be, the one closest under a looser match is still a likely one (smal:
    smoke)."""
    described = " (--help describes each)" if group in dict(GROUPS) else ""
    hint = did_you_mean(name, options) or did_you_mean(name, options, n=1, cutoff=0.4)
    return (f"{group}={name}: no such {group} option{hint}\n"
            f"  {group} options: {', '.join(options)}{described}")


def report_explained() -> None:
    """Make hydra.main end on a ConfigError with its message and exit status 1: Hydra would add "Set the environment
    variable HYDRA_FULL_ERROR=1 for a complete stack trace", a hint for internal errors, which this is not. With
    HYDRA_FULL_ERROR=1 set, Hydra's own reporting (the traceback) is left in place."""
    report = hydra_utils.run_and_report
    if getattr(report, "ends_explained", False):
        return

    def run_ending_explained(func: Callable[[], Any]) -> Any:
        def func_ending_explained() -> Any:
            try:
                return func()
            except ConfigError as err:
                if os.environ.get("HYDRA_FULL_ERROR") == "1":
                    raise
                print(err, file=sys.stderr)
                raise SystemExit(1) from None

        return report(func_ending_explained)

    run_ending_explained.ends_explained = True
    hydra_utils.run_and_report = run_ending_explained

"""The algorithm registry: config name -> Agent class (which also names its config schema).

Every module in this package is imported, and each concrete Agent subclass with a `name` registers
itself, so adding an algorithm is adding one module and one conf/algo/NAME.yaml. The module holds the
method's config (a dataclass over AlgoConfig whose `checks` hook gives each key it adds a check) and its Agent
subclass, which overrides the hooks its paper changes and adds its own attributes in `setup` (Agent.__init__
builds every agent). tests/test_algo_checks.py then asks for a bad value of each new key.
"""

from __future__ import annotations

import importlib
import pkgutil

from rdr.algos.base import REGISTRY, Agent, Diagnostics, EnvSpec

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")


def agent_class(name: str) -> type[Agent]:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"algo={name!r} is not an algorithm here; choose one of {sorted(REGISTRY)}") from None


__all__ = ["REGISTRY", "Agent", "Diagnostics", "EnvSpec", "agent_class"]

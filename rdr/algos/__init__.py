"""The algorithm registry: config name -> Agent class (which also names its config schema).

Every module in this package is imported, and each concrete Agent subclass with a `name` registers
itself, so adding an algorithm is adding one module and one conf/algo/NAME.yaml.
"""

from __future__ import annotations

import importlib
import pkgutil

from rdr.algos.base import REGISTRY, Agent, EnvSpec

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")


def agent_class(name: str) -> type[Agent]:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"algo={name!r} is not an algorithm here; choose one of {sorted(REGISTRY)}") from None


__all__ = ["REGISTRY", "Agent", "EnvSpec", "agent_class"]

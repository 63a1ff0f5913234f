"""TD3 (Fujimoto, van Hoof, Meger, ICML 2018): the single-actor reference; the base class's defaults."""

from __future__ import annotations

from dataclasses import dataclass

from rdr.algos.base import ActorCritic
from rdr.config.schema import AlgoConfig


@dataclass
class TD3Config(AlgoConfig):
    pass


class TD3(ActorCritic):
    name = "td3"
    config_class = TD3Config

import pytest
from helpers import TINY, compose_config


@pytest.fixture
def tiny():
    """Compose a tiny-budget config: tiny(*overrides)."""
    return lambda *overrides: compose_config(*TINY, *overrides)

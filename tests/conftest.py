"""Fixtures shared by the test modules; the helpers themselves are in helpers.py."""

import pytest

from helpers import hydra_compose


@pytest.fixture
def compose_cfg():
    """``compose_cfg([...overrides])`` -> the composed DictConfig."""
    def _compose(overrides=()):
        with hydra_compose(overrides) as cfg:
            return cfg
    return _compose

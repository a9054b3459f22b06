"""Fixtures shared by the experiments tests."""

from __future__ import annotations

import pytest

from hand_models.hand import load_hand


@pytest.fixture(scope="module")
def dexmart():
    """The Dexmart hand, loaded once per test module (20 joints, 15 actuators)."""
    return load_hand("dexmart")

"""What the fitting tests share: a small built-in model (8 identity, 6 expression, 4 albedo
modes) that keeps every solve quick."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def small(builtin):
    return builtin.truncated(8, 6, 4)

"""Shared fixtures; the helpers themselves live in helpers.py (importable by every test)."""
from __future__ import annotations

import pytest

from helpers import run_cli


@pytest.fixture
def cli():
    """``cli(*args, code=None)``: run heightmesh under click's CliRunner."""
    return run_cli


@pytest.fixture
def utm_transform():
    from affine import Affine

    return Affine(30.0, 0.0, 500000.0, 0.0, -30.0, 5000000.0)

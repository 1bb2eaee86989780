"""Fixtures shared by the test modules: small dry-run configs, capture bytes, a free port.

The config fixtures are factories (``small_config(tmp_path, faults=..., name=...)``) so a test
can make several configs, each cut down from a shipped dry-run config in ``configs/``; the
builders themselves are in ``builders.py``. Session-scoped: they are pure functions, so module
fixtures can use them too.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import builders
import pytest


@pytest.fixture(scope="session")
def small_config() -> Callable[..., Path]:
    """Factory of the small corridor (monostatic) dry-run config: ``builders.corridor_config``."""
    return builders.corridor_config


@pytest.fixture(scope="session")
def small_hall_config() -> Callable[..., Path]:
    """Factory of the small hall (bistatic) dry-run config: ``builders.hall_config``."""
    return builders.hall_config


@pytest.fixture(scope="session")
def data_bytes() -> Callable[[Path], dict[str, bytes]]:
    """Reader of a run's capture data files: ``builders.capture_data_bytes``."""
    return builders.capture_data_bytes


@pytest.fixture(scope="session")
def free_port() -> Callable[[], int]:
    """Finder of a free loopback TCP port: ``builders.free_tcp_port``."""
    return builders.free_tcp_port

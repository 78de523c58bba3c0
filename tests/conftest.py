"""Shared fixtures: where the real data lives, and a private ROS domain for each test process."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Real data belongs to others: it is read from ../shared/data relative to the project root and
# never copied into the repository. Tests that need it skip when it is absent.
SHARED_DATA = (ROOT / '..' / 'shared' / 'data').resolve()


def _data_dir(name: str) -> Path:
    d = SHARED_DATA / name
    if not d.is_dir():
        pytest.skip(f'real data {d} is absent (see ../shared/data/README.md)')
    return d


@pytest.fixture
def grimage_dir() -> Path:
    return _data_dir('grimage-dancer')


@pytest.fixture
def uu_dir() -> Path:
    return _data_dir('uu-seated')


@pytest.fixture
def motions_dir() -> Path:
    return _data_dir('motions')


@pytest.fixture(scope='session')
def ros_domain_id() -> int:
    """A ROS_DOMAIN_ID of this test process's own, so parallel runs do not cross."""
    domain = 1 + os.getpid() % 100
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return domain


def pytest_collection_modifyitems(session, config, items):
    """The check that the installed numba caches cover the nodes (test_jit_cache.py) first: the
    other tests compile kernels into the same caches and would hide a gap of the warm-up."""
    items.sort(key=lambda item: item.get_closest_marker('jit_cache') is None)

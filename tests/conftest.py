"""Shared fixtures: the kernel cache goes to a per-session folder unless one is set."""

import os

import pytest


def pytest_configure(config):
    # Keep the user's ~/.cache clean in CI runs while still exercising the on-disk cache.
    os.environ.setdefault("SPACEMPC_CACHE_DIR", os.path.join(str(config.rootpath), ".pytest_cache", "spacempc-kernels"))


@pytest.fixture(scope="session")
def rigid_problem():
    from spacempc import compile_ocp
    from spacempc.models import rigid_body

    return compile_ocp(rigid_body())


@pytest.fixture(scope="session")
def chain_problem():
    from spacempc import compile_ocp
    from spacempc.models import flexible_chain

    return compile_ocp(flexible_chain())

"""Fixtures of the core tests: the default generic head, its skin network and its fitted muscle drive, built once per
session (the head takes ~15 s). Treat them as read-only."""

import pytest


@pytest.fixture(scope="session")
def head():
    from mimetic.core.scan import generic_head
    return generic_head()


@pytest.fixture(scope="session")
def drive(head):
    from mimetic.core.muscle_drive import build_drive
    return build_drive(head)


@pytest.fixture(scope="session")
def net(head):
    from mimetic.core.skin import build_network
    return build_network(head)

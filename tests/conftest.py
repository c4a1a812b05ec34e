"""Shared fixtures: a real zenoh router on loopback, sessions, temp dirs. No zenoh mocks."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from handover.tools.procs import ManagedProcess, free_port, wait_for_port
from handover.transport.bus import Bus, open_session
from handover.transport.zenoh_config import ZenohSettings


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Run the multi-host tests last: they load both cores with a dozen processes, and the
    kernel tears their network namespaces down in the background afterwards; the timing-
    sensitive tests elsewhere should not run in that wake."""
    items.sort(key=lambda item: item.get_closest_marker("netns") is not None)


@pytest.fixture(scope="session")
def router_endpoint() -> Iterator[str]:
    """An in-process zenoh router on a free loopback port, for the whole test session."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = open_session(ZenohSettings(mode="router", connect=(), listen=(ep,)))
    wait_for_port("127.0.0.1", port)
    yield ep
    router.close()


@pytest.fixture
def zsettings(router_endpoint: str) -> ZenohSettings:
    return ZenohSettings(connect=(router_endpoint,))


@pytest.fixture
def session(zsettings: ZenohSettings) -> Iterator[zenoh.Session]:
    s = open_session(zsettings)
    yield s
    s.close()


@pytest.fixture
def bus_factory(zsettings: ZenohSettings) -> Iterator[Callable[[str], Bus]]:
    made: list[Bus] = []

    def make(name: str) -> Bus:
        b = Bus(zsettings, name)
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


@pytest.fixture
def router_process(tmp_path: Path) -> Iterator[tuple[str, ManagedProcess]]:
    """A separate ``handover router`` process (for tests that kill or restart it)."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    p = ManagedProcess(
        "router",
        [sys.executable, "-m", "handover", "router", "-l", ep],
        log_path=tmp_path / "router.log",
    )
    wait_for_port("127.0.0.1", port)
    yield ep, p
    p.stop()

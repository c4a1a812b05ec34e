"""Network namespaces that stand in for the cell's hosts, wired to one switch.

One namespace per host (sensor PCs A and B, robot PC C, laptop L) and a test-owned "switch"
namespace holding a Linux bridge; each host has ``eth0``, a veth whose peer is a bridge port
in the switch namespace. Cutting a host's cable is ``ip link set <port> down`` in the switch
(the host sees NO-CARRIER, exactly like an unplugged cable). Names are unique per run so
concurrent runs do not collide; :meth:`Lab.down` removes everything, and is safe to call twice.
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass, field

__all__ = ["HOSTS", "Host", "Lab", "netns_unavailable_reason"]

SUBNET = "10.77.0"

#: logical name → (last address octet, what runs there)
HOSTS: dict[str, tuple[int, str]] = {
    "c": (1, "robot PC: router, fusion, planner, arm_ctrl, world, recorder"),
    "a": (11, "sensor PC A: kinect_top"),
    "b": (12, "sensor PC B: kinect_bottom"),
    "l": (21, "laptop: monitor (client)"),
}


def _run(argv: Sequence[str], check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(argv), check=check, capture_output=True, text=True, timeout=30)


def netns_unavailable_reason() -> str | None:
    """Why network namespaces cannot be used here, or None if they can."""
    if os.geteuid() != 0:
        return "needs root (network namespaces, veth, bridge)"
    if shutil.which("ip") is None:
        return "iproute2's `ip` is not installed"
    name = f"hoprobe{secrets.token_hex(3)}"
    try:
        r = _run(["ip", "netns", "add", name], check=False)
        if r.returncode != 0:
            return f"`ip netns add` fails: {r.stderr.strip()}"
        r = _run(
            ["ip", "-n", name, "link", "add", "p0", "type", "veth", "peer", "name", "p1"],
            check=False,
        )
        if r.returncode != 0:
            return f"cannot create veth pairs: {r.stderr.strip()}"
        r = _run(["ip", "-n", name, "link", "add", "br0", "type", "bridge"], check=False)
        if r.returncode != 0:
            return f"cannot create a bridge: {r.stderr.strip()}"
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"`ip netns` unusable: {exc}"
    finally:
        _run(["ip", "netns", "del", name], check=False)
    return None


@dataclass(frozen=True)
class Host:
    key: str
    netns: str
    ip: str
    port: str  # the bridge port (in the switch namespace) of this host's cable


@dataclass
class Lab:
    prefix: str = field(default_factory=lambda: f"ho{secrets.token_hex(3)}")
    hosts: dict[str, Host] = field(default_factory=dict)
    _created: list[str] = field(default_factory=list)

    @property
    def switch(self) -> str:
        return f"{self.prefix}-sw"

    def up(self) -> Lab:
        try:
            self._add_ns(self.switch)
            sw = self.switch
            _run(["ip", "-n", sw, "link", "add", "br0", "type", "bridge"])
            _run(["ip", "-n", sw, "link", "set", "br0", "up"])
            for key, (octet, _) in HOSTS.items():
                ns = f"{self.prefix}-{key}"
                self._add_ns(ns)
                port = f"p-{key}"
                _run(
                    [
                        "ip",
                        "-n",
                        sw,
                        "link",
                        "add",
                        port,
                        "type",
                        "veth",
                        "peer",
                        "name",
                        "eth0",
                        "netns",
                        ns,
                    ]
                )
                _run(["ip", "-n", sw, "link", "set", port, "master", "br0"])
                _run(["ip", "-n", sw, "link", "set", port, "up"])
                ip = f"{SUBNET}.{octet}"
                _run(["ip", "-n", ns, "addr", "add", f"{ip}/24", "dev", "eth0"])
                _run(["ip", "-n", ns, "link", "set", "eth0", "up"])
                _run(["ip", "-n", ns, "link", "set", "lo", "up"])
                self.hosts[key] = Host(key, ns, ip, port)
        except BaseException:
            self.down()
            raise
        return self

    def _add_ns(self, name: str) -> None:
        _run(["ip", "netns", "add", name])
        self._created.append(name)

    def argv(self, key: str, cmd: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", self.hosts[key].netns, *cmd]

    def cut(self, key: str) -> None:
        """Unplug host ``key``'s cable (its switch port goes down)."""
        _run(["ip", "-n", self.switch, "link", "set", self.hosts[key].port, "down"])

    def restore(self, key: str) -> None:
        _run(["ip", "-n", self.switch, "link", "set", self.hosts[key].port, "up"])

    def down(self) -> None:
        for name in reversed(self._created):
            _run(["ip", "netns", "del", name], check=False)
        self._created.clear()
        self.hosts.clear()

    def __enter__(self) -> Lab:
        return self.up()

    def __exit__(self, *exc: object) -> None:
        self.down()

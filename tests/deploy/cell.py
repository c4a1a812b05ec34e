"""The deployed cell under test: deploy/ installed per host into temp roots, run in namespaces.

* :func:`stage` runs ``deploy/gen-certs.sh`` and ``deploy/install.sh --destdir`` for every host
  (robot-pc, sensor-a, sensor-b, laptop), exactly as an operator would, then relocates the
  staged tree: the absolute ``/etc/handover/...`` paths inside it (zenoh configs, env files,
  unit command lines) are mapped onto the temp root, since no chroot is used.
* :class:`Cell` starts processes from the *installed units*: the unit's ``ExecStart=``,
  ``EnvironmentFile=``, ``StateDirectory=`` and ``WatchdogSec=`` are read and applied the way
  systemd would (``%i``, ``$VAR`` word splitting), the installed ``handover`` executable is
  replaced by this interpreter's ``python -m handover``, and each process gets its own
  ``NOTIFY_SOCKET`` so the test sees its ``READY=1`` and ``WATCHDOG=1`` as systemd would.
* Name resolution: each namespace gets ``/etc/netns/<ns>/hosts`` (iproute2 bind-mounts it
  over ``/etc/hosts`` for ``ip netns exec``) so ``robot-pc`` resolves as on the real hosts
  and TLS checks the router's name exactly as deployed.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from handover.tools.procs import ManagedProcess

from .netns import Lab

__all__ = [
    "DEPLOY",
    "HOST_OF",
    "INSTALLED_BIN",
    "REPO",
    "Cell",
    "NotifySocket",
    "ProbeLog",
    "Proc",
    "Staged",
    "apply_sysctl",
    "parse_env_file",
    "parse_unit",
    "run_checked",
    "stage",
]

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
INSTALLED_BIN = "/opt/handover/venv/bin/handover"
#: lab host key → deployed host name (certificate CN, deploy/env/<name>.env)
HOST_OF = {"c": "robot-pc", "a": "sensor-a", "b": "sensor-b", "l": "laptop"}


# -- staging ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Staged:
    base: Path
    pki: Path

    def root(self, host: str) -> Path:
        return self.base / host

    def map(self, host: str, text: str) -> str:
        """Absolute /etc/handover and /var/lib/handover paths → inside the host's temp root."""
        r = str(self.root(host))
        return text.replace("/etc/handover/", f"{r}/etc/handover/").replace(
            "/var/lib/handover", f"{r}/var/lib/handover"
        )


def run_checked(argv: Sequence[str]) -> str:
    r = subprocess.run(list(argv), capture_output=True, text=True, timeout=120, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return r.stdout


def stage(base: Path) -> Staged:
    """Certificates and one installed tree per host under ``base``."""
    pki = base / "pki"
    run_checked(["bash", str(DEPLOY / "gen-certs.sh"), "-o", str(pki), "-d", "30"])
    st = Staged(base, pki)
    for host in HOST_OF.values():
        run_checked(
            [
                "bash",
                str(DEPLOY / "install.sh"),
                "--host",
                host,
                "--sim",
                "--no-venv",
                "--no-enable",
                "--destdir",
                str(st.root(host)),
                "--tls",
                str(pki / host),
            ]
        )
        for f in (st.root(host) / "etc/handover/zenoh").glob("*.json5"):
            f.write_text(st.map(host, f.read_text()))
    return st


# -- units and env files ---------------------------------------------------------------------
def parse_env_file(path: Path) -> dict[str, str]:
    """systemd EnvironmentFile= syntax: KEY=VALUE lines, # comments, optional quotes."""
    out: dict[str, str] = {}
    for line in path.read_text().splitlines():
        s = line.strip()
        if not s or s.startswith(("#", ";")):
            continue
        k, sep, v = s.partition("=")
        if not sep:
            raise ValueError(f"{path}: not KEY=VALUE: {line!r}")
        v = v.strip()
        if len(v) >= 2 and v[0] == v[-1] and v[0] in "'\"":
            v = v[1:-1]
        out[k.strip()] = v
    return out


def parse_unit(path: Path) -> dict[str, list[str]]:
    """``{"Section.Key": [values...]}`` of a unit file (continuation lines joined)."""
    out: dict[str, list[str]] = {}
    section = ""
    pending = ""
    for raw in path.read_text().splitlines():
        line = pending + raw.strip()
        pending = ""
        if line.endswith("\\"):
            pending = line[:-1] + " "
            continue
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        k, _, v = line.partition("=")
        out.setdefault(f"{section}.{k.strip()}", []).append(v.strip())
    return out


_VAR = re.compile(r"^\$(\w+)$|^\$\{(\w+)\}$")


def exec_argv(exec_start: str, instance: str | None, env: dict[str, str]) -> list[str]:
    """ExecStart= → argv, with systemd's specifier and variable rules for what we use."""
    s = exec_start.lstrip("-@+!:")
    if instance is not None:
        s = s.replace("%i", instance).replace("%I", instance)
    s = s.replace("%%", "%")
    argv: list[str] = []
    for word in shlex.split(s):
        m = _VAR.match(word)
        if m and m.group(1):  # $VAR: split into words; unset → nothing
            argv.extend(env.get(m.group(1), "").split())
        elif m:  # ${VAR}: one word
            argv.append(env.get(m.group(2), ""))
        else:
            argv.append(word)
    py = [sys.executable, "-m", "handover"]
    if argv and argv[0] == INSTALLED_BIN:
        return py + argv[1:]
    # /bin/sh -c '... exec /opt/handover/venv/bin/handover ...'
    return [w.replace(INSTALLED_BIN, " ".join(shlex.quote(x) for x in py)) for w in argv]


# -- sd_notify -------------------------------------------------------------------------------
class NotifySocket:
    """A datagram socket standing in for systemd's notification socket for one process."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.messages: list[tuple[int, str]] = []
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(path))
        self._sock.settimeout(0.2)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            t = time.time_ns()
            with self._lock:
                for line in data.decode(errors="replace").splitlines():
                    self.messages.append((t, line))

    def first(self, what: str, after_ns: int = 0) -> int | None:
        with self._lock:
            return next((t for t, m in self.messages if m == what and t >= after_ns), None)

    def count(self, what: str) -> int:
        with self._lock:
            return sum(1 for _, m in self.messages if m == what)

    def close(self) -> None:
        self._stop.set()
        self._sock.close()
        self._thread.join(1.0)


# -- the probe's log ---------------------------------------------------------------------------
class ProbeLog:
    """Reads the probe's JSON lines as they are written."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.events: list[dict[str, Any]] = []
        self._pos = 0
        self._partial = ""

    def refresh(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return self.events
        with open(self.path, encoding="utf-8") as f:
            f.seek(self._pos)
            chunk = f.read()
            self._pos = f.tell()
        data = self._partial + chunk
        lines = data.split("\n")
        self._partial = lines.pop()
        self.events.extend(json.loads(x) for x in lines if x)
        return self.events

    def of(self, kind: str, after_ns: int = 0) -> list[dict[str, Any]]:
        self.refresh()
        return [e for e in self.events if e["k"] == kind and e["t"] >= after_ns]

    def first(
        self, kind: str, pred: Callable[[dict[str, Any]], bool] = lambda e: True, after_ns: int = 0
    ) -> dict[str, Any] | None:
        return next((e for e in self.of(kind, after_ns) if pred(e)), None)

    def wait(
        self,
        kind: str,
        pred: Callable[[dict[str, Any]], bool] = lambda e: True,
        after_ns: int = 0,
        timeout_s: float = 30.0,
        what: str = "",
        alive: Callable[[], None] | None = None,
    ) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        ev = threading.Event()
        while True:
            got = self.first(kind, pred, after_ns)
            if got is not None:
                return got
            if alive is not None:
                alive()
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what or kind}")
            ev.wait(0.02)


# -- processes -----------------------------------------------------------------------------------
@dataclass
class Proc:
    name: str
    host: str  # lab key
    proc: ManagedProcess
    notify: NotifySocket
    argv: list[str]
    env: dict[str, str]
    netns: str

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.alive()

    def ready_ns(self) -> int | None:
        return self.notify.first("READY=1")


@dataclass
class Cell:
    """Processes of one test run across the lab's hosts; :meth:`close` stops them all."""

    lab: Lab
    staged: Staged
    logs: Path
    procs: dict[str, Proc] = field(default_factory=dict)
    retired: list[Proc] = field(default_factory=list)
    #: The ``--set`` arguments each service instance was started with (a restart reuses them).
    extras: dict[str, list[str]] = field(default_factory=dict)
    _sockdir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="ho-ntf-")))
    _n: int = 0

    # -- starting -----------------------------------------------------------------------------
    def start_unit(
        self,
        host: str,
        unit: str,
        instance: str | None = None,
        extra: Sequence[str] = (),
        name: str | None = None,
        env_extra: dict[str, str] | None = None,
    ) -> Proc:
        """Start what ``unit`` (an installed unit of ``host``) runs, as systemd would."""
        hname = HOST_OF[host]
        root = self.staged.root(hname)
        u = parse_unit(root / "etc/systemd/system" / unit)
        env: dict[str, str] = {}
        for ef in u.get("Service.EnvironmentFile", []):
            optional = ef.startswith("-")
            p = ef.lstrip("-")
            if instance is not None:
                p = p.replace("%i", instance)
            mapped = Path(self.staged.map(hname, p))
            if not mapped.exists():
                if optional:
                    continue
                raise FileNotFoundError(f"{unit}: EnvironmentFile {p} is not installed")
            env.update(parse_env_file(mapped))
        env = {k: self.staged.map(hname, v) for k, v in env.items()}
        for sd in u.get("Service.StateDirectory", []):
            d = root / "var/lib" / sd
            d.mkdir(parents=True, exist_ok=True)
            env["STATE_DIRECTORY"] = str(d)
        (exec_start,) = u["Service.ExecStart"]
        argv = [self.staged.map(hname, w) for w in exec_argv(exec_start, instance, env)]
        argv += list(extra)
        if env_extra:
            env.update(env_extra)
        label = name or (instance if instance else unit.split(".", maxsplit=1)[0])
        return self._spawn(label, host, argv, env, u)

    def start_tool(
        self, host: str, name: str, argv: Sequence[str], env_extra: dict[str, str] | None = None
    ) -> Proc:
        """Any command on ``host`` with that host's zenoh environment (host.env)."""
        hname = HOST_OF[host]
        env = parse_env_file(self.staged.root(hname) / "etc/handover/host.env")
        env = {k: self.staged.map(hname, v) for k, v in env.items()}
        env.update(env_extra or {})
        return self._spawn(name, host, list(argv), env, {})

    def _spawn(
        self, name: str, host: str, argv: list[str], env: dict[str, str], unit: dict[str, list[str]]
    ) -> Proc:
        if name in self.procs and self.procs[name].alive():
            raise RuntimeError(f"{name} is already running")
        if name in self.procs:
            self.retired.append(self.procs.pop(name))
        self._n += 1
        sock = NotifySocket(self._sockdir / f"{self._n}.sock")
        # nothing from the test runner's environment may steer the services' zenoh settings
        env = {**{k: "" for k in os.environ if k.startswith("HANDOVER_ZENOH_")}, **env}
        env["NOTIFY_SOCKET"] = str(sock.path)
        wd = unit.get("Service.WatchdogSec")
        env["WATCHDOG_USEC"] = str(int(float(wd[0].rstrip("s")) * 1_000_000)) if wd else ""
        env.setdefault("PYTHONUNBUFFERED", "1")
        ns = self.lab.hosts[host].netns
        log = self.logs / f"{name}.log"
        mp = ManagedProcess(name, argv, log_path=log, env=env, netns=ns)
        p = Proc(name, host, mp, sock, argv, env, ns)
        self.procs[name] = p
        return p

    # -- watching -----------------------------------------------------------------------------
    def check_alive(self, names: Sequence[str] | None = None) -> None:
        """Raise (with the end of its log) if a process died."""
        for n in names if names is not None else list(self.procs):
            p = self.procs[n]
            rc = p.proc.returncode()
            if rc is not None:
                raise AssertionError(f"{n} on host {p.host} exited with {rc}:\n{p.proc.tail(25)}")

    def wait_ready(self, names: Sequence[str], timeout_s: float = 60.0) -> dict[str, int]:
        """Wait for READY=1 from each (as Type=notify does); returns their ready times."""
        deadline = time.monotonic() + timeout_s
        ev = threading.Event()
        while True:
            self.check_alive(names)
            ready = {n: self.procs[n].ready_ns() for n in names}
            if all(v is not None for v in ready.values()):
                return {k: v for k, v in ready.items() if v is not None}
            if time.monotonic() > deadline:
                missing = [n for n, v in ready.items() if v is None]
                raise AssertionError(f"no READY=1 after {timeout_s} s from {missing}")
            ev.wait(0.05)

    def probe(self, host: str = "c", frames: bool = False) -> ProbeLog:
        out = self.logs / f"probe-{host}.jsonl"
        argv = [sys.executable, str(Path(__file__).with_name("probe.py")), "--out", str(out)]
        if frames:
            argv.append("--frames")
        self.start_tool(host, f"probe-{host}", argv)
        log = ProbeLog(out)
        log.wait(
            "open",
            timeout_s=30.0,
            what="the probe's session",
            alive=lambda: self.check_alive([f"probe-{host}"]),
        )
        return log

    def pids(self) -> dict[str, int]:
        return {n: p.pid for n, p in self.procs.items()}

    # -- stopping -----------------------------------------------------------------------------
    def close(self) -> None:
        for p in reversed(list(self.procs.values()) + self.retired):
            try:
                p.proc.stop(timeout_s=3.0)
            finally:
                p.notify.close()
        shutil.rmtree(self._sockdir, ignore_errors=True)


def host_files(lab: Lab) -> list[Path]:
    """Per-namespace /etc/hosts (``ip netns exec`` bind-mounts /etc/netns/<ns>/hosts)."""
    made = []
    c_ip = lab.hosts["c"].ip
    for h in lab.hosts.values():
        d = Path("/etc/netns") / h.netns
        d.mkdir(parents=True, exist_ok=True)
        f = d / "hosts"
        f.write_text(f"127.0.0.1 localhost\n{c_ip} robot-pc\n{h.ip} {HOST_OF[h.key]}\n")
        made.append(d)
    return made


def _per_network_namespace(conf: Path) -> bool:
    """Whether every setting of a sysctl file belongs to a network namespace (``net.*``): the
    hosts here are namespaces of one machine, so a host-wide one (``kernel.*``) would change
    the machine running the tests, not the host it stands for."""
    keys = [
        line.split("=", 1)[0].strip()
        for line in conf.read_text().splitlines()
        if line.strip() and not line.lstrip().startswith(("#", ";"))
    ]
    return all(k.startswith("net.") for k in keys)


def apply_sysctl(lab: Lab, staged: Staged) -> dict[str, list[str]]:
    """What install.sh put in /etc/sysctl.d on each host, applied in that host's namespace
    (the files of network-namespaced settings; host-wide ones are installed, not applied)."""
    applied: dict[str, list[str]] = {}
    for key, h in lab.hosts.items():
        for f in sorted((staged.root(HOST_OF[key]) / "etc/sysctl.d").glob("*.conf")):
            if not _per_network_namespace(f):
                continue
            run_checked(lab.argv(key, ["sysctl", "-q", "-p", str(f)]))
            applied.setdefault(h.netns, []).append(f.name)
    return applied


def remove_host_files(dirs: Sequence[Path]) -> None:
    for d in dirs:
        shutil.rmtree(d, ignore_errors=True)
    with contextlib.suppress(OSError):
        Path("/etc/netns").rmdir()  # only if empty: others may use it


# -- the whole cell --------------------------------------------------------------------------
#: what runs where: (lab host, instance) of handover@.service
SERVICES: tuple[tuple[str, str], ...] = (
    ("a", "kinect_top"),
    ("b", "kinect_bottom"),
    ("c", "fusion"),
    ("c", "planner"),
    ("c", "arm_ctrl"),
    ("c", "world"),
)
SERVICE_NAMES = tuple(n for _, n in SERVICES)


def start_cell(
    cell: Cell,
    *,
    recorder: bool = False,
    frames: bool = False,
    sets: dict[str, list[str]] | None = None,
    scenario: Path | None = None,
) -> ProbeLog:
    """Router, probe (on C), [recorder], then every service; returns once all are READY.

    ``scenario``: the scenario file every simulated part uses (world, sensors, fusion's and the
    arm's simulated adapters, the planner's box).

    The fusion runs as installed, drift test included (until stop 18 it ran with the test off:
    it flagged the spec-sheet tracker model's own noise, see docs/drift.md)."""
    if scenario is not None:
        keys = {
            "world": "scenario",
            "planner": "sim_scenario",
            "kinect_top": "sim.scenario",
            "kinect_bottom": "sim.scenario",
            "fusion": "sim.scenario",
            "arm_ctrl": "sim.scenario",
        }
        sets = {k: [*(sets or {}).get(k, []), f"{v}={scenario}"] for k, v in keys.items()}
    cell.start_unit("c", "handover-router.service", name="router")
    cell.wait_ready(["router"], 30.0)
    probe = cell.probe("c", frames=frames)
    names: list[str] = []
    if recorder:
        cell.start_unit("c", "handover-recorder.service", name="recorder")
    for host, inst in SERVICES:
        extra: list[str] = []
        for s in (sets or {}).get(inst, []):
            extra += ["--set", s]
        cell.start_unit(host, "handover@.service", inst, extra=extra)
        cell.extras[inst] = extra
        names.append(inst)
    cell.wait_ready(names, 120.0)
    return probe


def workspace(staged: Staged) -> tuple[list[float], list[float]]:
    """The arm controller's workspace box, from its installed settings."""
    cfg = tomllib.loads(
        (staged.root("robot-pc") / "etc/handover/services/arm_ctrl.toml").read_text()
    )
    s = cfg["safety"]
    return list(s["workspace_min_in_robot_m"]), list(s["workspace_max_in_robot_m"])


def excursion(
    states: Sequence[dict[str, Any]], lo: Sequence[float], hi: Sequence[float]
) -> dict[str, Any]:
    """Envelope of both grippers over ``states`` and its smallest margin to the box (m)."""
    pts = [p for s in states for p in (s["pl"], s["pr"])]
    if not pts:
        return {"n": 0}
    mins = [min(p[i] for p in pts) for i in range(3)]
    maxs = [max(p[i] for p in pts) for i in range(3)]
    margin = min(min(mins[i] - lo[i], hi[i] - maxs[i]) for i in range(3))
    p0 = states[0]["pl"], states[0]["pr"]
    travel = max(
        max(
            sum((a - b) ** 2 for a, b in zip(s["pl"], p0[0], strict=True)) ** 0.5,
            sum((a - b) ** 2 for a, b in zip(s["pr"], p0[1], strict=True)) ** 0.5,
        )
        for s in states
    )
    return {
        "n": len(states),
        "min_m": [round(v, 3) for v in mins],
        "max_m": [round(v, 3) for v in maxs],
        "margin_m": round(margin, 3),
        "max_travel_m": round(travel, 3),
    }

"""``handover monitor``: a live terminal view of the bus, for a laptop in client mode."""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TextIO

from handover import codec
from handover.keys import FUSED_HANDS, HEALTH, PLANNER_STATUS, AliveToken, key, key_info_for
from handover.msgs import FusedHands, Health, PlannerStatus
from handover.transport.bus import Bus, RawSample

__all__ = ["RED", "RESET", "KeyStats", "Monitor"]

#: ANSI colours for a terminal (``render(color=False)`` leaves them out).
RED = "\x1b[31;1m"
RESET = "\x1b[0m"


@dataclass
class KeyStats:
    count: int = 0
    bytes_last: int = 0
    last_recv_ns: int = 0
    recent: deque[int] = field(default_factory=lambda: deque(maxlen=256))

    def rate_hz(self, now_ns: int, window_s: float = 2.0) -> float:
        lo = now_ns - int(window_s * 1e9)
        n = sum(1 for t in self.recent if t >= lo)
        return n / window_s


class Monitor:
    def __init__(self, bus: Bus, keyexpr: str = "handover/**") -> None:
        self._lock = threading.Lock()
        self.keys: dict[str, KeyStats] = {}
        self.alive: dict[str, bool] = {}
        #: Services whose liveliness token says they are simulated.
        self.simulated: set[str] = set()
        self.hands: FusedHands | None = None
        self.planner: PlannerStatus | None = None
        #: The fusion service's health: its drift gauges say which sensor, by how much, since.
        self.fusion_health: Health | None = None
        self._fusion_health_key = key(HEALTH, service="fusion")
        self.bad = 0
        bus.subscribe(keyexpr, None, mode="latest", depth=1, wake=False, on_sample=self._on)
        bus.watch_alive_tokens(self._on_alive)

    def _on_alive(self, token: AliveToken, up: bool) -> None:
        with self._lock:
            self.alive[token.name] = up
            if token.simulated and up:
                self.simulated.add(token.name)
            elif up:
                self.simulated.discard(token.name)

    def _on(self, s: RawSample) -> None:
        with self._lock:
            st = self.keys.setdefault(s.key, KeyStats())
            st.count += 1
            st.bytes_last = len(s.payload)
            st.last_recv_ns = s.recv_ns
            st.recent.append(s.recv_ns)
        try:
            if s.key == FUSED_HANDS:
                self.hands = codec.decode(FusedHands, s.payload)
            elif s.key == PLANNER_STATUS:
                self.planner = codec.decode(PlannerStatus, s.payload)
            elif s.key == self._fusion_health_key:
                self.fusion_health = codec.decode(Health, s.payload)
        except codec.DecodeError:
            self.bad += 1

    def render(self, now_ns: int | None = None, *, color: bool = True) -> str:
        """The view as text; simulated services are marked SIMULATED (in red with ``color``)."""
        now = now_ns or time.time_ns()
        lines = [f"handover monitor  {time.strftime('%H:%M:%S')}", ""]
        lines.append(f"{'key':44} {'rate Hz':>8} {'age ms':>8} {'bytes':>7} {'type':>16}")
        with self._lock:
            items = sorted(self.keys.items())
            alive = dict(self.alive)
            simulated = set(self.simulated)
        for k, st in items:
            info = key_info_for(k)
            typ = info.message.__name__ if info and info.message else "?"
            age = (now - st.last_recv_ns) / 1e6
            lines.append(
                f"{k[:44]:44} {st.rate_hz(now):8.1f} {age:8.0f} {st.bytes_last:7d} {typ:>16}"
            )
        lines.append("")
        mark = f"{RED}SIMULATED{RESET}" if color else "SIMULATED"
        up = [f"{n} {mark}" if n in simulated else n for n, a in sorted(alive.items()) if a]
        down = [n for n, a in sorted(alive.items()) if not a]
        lines.append(
            "alive: " + (", ".join(up) or "-") + ("   gone: " + ", ".join(down) if down else "")
        )
        if any(alive.get(n) for n in simulated):
            lines.append(f"{mark}: " + ", ".join(sorted(n for n in simulated if alive.get(n))))
        h = self.hands
        if h is not None:
            lines.append(f"fusion ({h.method}):")
            for side, est in (("left", h.left), ("right", h.right)):
                w = "  ".join(
                    f"{sid}={wt:.2f}{'*' if o else ''}{'(stale)' if st_ else ''}"
                    for sid, wt, o, st_ in zip(
                        h.sensor_ids, est.weights, est.occluded, est.stale, strict=True
                    )
                )
                p = est.position_in_robot_m
                lines.append(
                    f"  {side:5} valid={est.valid!s:5} palm={est.palm_mode:7} "
                    f"p=({p[0]:+.3f},{p[1]:+.3f},{p[2]:+.3f})  w: {w}"
                )
        lines += self._drift_lines()
        pl = self.planner
        if pl is not None:
            lines.append(
                f"planner: {pl.state} leader={pl.leader} palm={pl.palm_mode} "
                f"err={pl.delivery_error_m:.3f} m  {pl.reason}"
            )
        if self.bad:
            lines.append(f"undecodable samples: {self.bad}")
        return "\n".join(lines)

    def _drift_lines(self) -> list[str]:
        """The drift test per sensor, from the fusion's health gauges (``drift_<sensor>_*``);
        without them, the sensors FusedHands names."""
        hh, hands = self.fusion_health, self.hands
        g = hh.gauges if hh is not None else {}
        sensors = sorted({k[6:-5] for k in g if k.startswith("drift_") and k.endswith("_flag")})
        out = []
        for sid in sensors:
            v = {k: g.get(f"drift_{sid}_{k}", 0.0) for k in ("flag", "mm", "deg", "stat")}
            v["threshold"] = g.get(f"drift_{sid}_threshold", 0.0)
            fig = (
                f"{v['mm']:.0f} mm, {v['deg']:.1f}° (statistic {v['stat']:.0f}, flags above "
                f"{v['threshold']:.0f})"
            )
            held = bool(g.get(f"drift_{sid}_held", 0.0))
            if v["flag"]:
                since = time.strftime(
                    "%H:%M:%S", time.localtime(g.get(f"drift_{sid}_since_s", 0.0))
                )
                if g.get(f"drift_{sid}_resolved", 0.0):
                    state = (
                        "delivery held while the refinement is polished"
                        if held
                        else "delivery allowed; verifying"
                    )
                    out.append(
                        f"calibration: {sid} flagged since {since}, resolved by an applied "
                        f"refinement ({state}): {fig}"
                    )
                else:
                    out.append(f"calibration DRIFT: {sid} flagged since {since}: {fig}")
            elif held:
                out.append(
                    f"calibration: {sid} agrees with the reference, its refinement is being "
                    f"polished (delivery held): {fig}"
                )
            else:
                out.append(f"calibration: {sid} agrees with the reference: {fig}")
        if not sensors and hands is not None and hands.calibration_drift:
            out.append(f"calibration DRIFT: {', '.join(hands.calibration_drift)} flagged")
        tilted = sorted({k[5:-5] for k in g if k.startswith("tilt_") and k.endswith("_flag")})
        if tilted:
            out.append(
                "accelerometers: "
                + ", ".join(
                    f"{sid} {g.get(f'tilt_{sid}_deg', 0.0):.2f}°"
                    + (
                        " TILTED"
                        if g.get(f"tilt_{sid}_flag", 0.0)
                        else ("" if g.get(f"tilt_{sid}_decided", 0.0) else " (undecided)")
                    )
                    for sid in tilted
                )
                + " from their calibrated up"
            )
        return out

    def run(
        self,
        stop: threading.Event,
        out: TextIO = sys.stdout,
        period_s: float = 1.0,
        clear: bool = True,
    ) -> None:
        color = out.isatty()
        while not stop.wait(period_s):
            text = self.render(color=color)
            if clear:
                out.write("\x1b[H\x1b[2J")
            out.write(text + "\n")
            out.flush()

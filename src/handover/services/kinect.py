"""Body-tracking sensor service: one implementation, one configured instance per sensor.

The frames come from the source named by ``source`` (:data:`handover.adapters.sources.SOURCES`):
``k4abt`` (a live Azure Kinect), ``k4abt-json`` / ``k4abt-csv`` / ``replay`` (recordings),
``sim`` (the simulated world through this sensor's model). Each source has its own settings
table, named like the source (``[k4abt]``, ``[k4abt_json]``, ``[k4abt_csv]``, ``[replay]``,
``[sim]``). A recording's frames are published on the instants its time base says (see
:mod:`handover.adapters.sources.recording`), not at the loop's next tick. When several bodies are
in view the receiver is chosen by :mod:`handover.perception.receiver`.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Literal

from pydantic import Field, model_validator

from handover.adapters import preflight_adapter
from handover.adapters.sources import (
    SOURCES,
    KnowsDueTimes,
    SourceContext,
    SourceFailed,
    SourceUnavailable,
    open_frame_source,
    source_spec,
)
from handover.adapters.sources import k4abt_csv as csv_source
from handover.adapters.sources import k4abt_json as json_source
from handover.adapters.sources import k4abt_live as live_source
from handover.adapters.sources import replay as replay_source
from handover.adapters.sources import sim as sim_source
from handover.config import ServiceSettings, register_service
from handover.keys import SENSOR_BODY, key
from handover.msgs import BodyFrame
from handover.msgs.base import SensorId
from handover.perception.receiver import ReceiverParams
from handover.transport.bus import Bus
from handover.transport.runtime import ServiceStartError, run_service

__all__ = ["KinectService", "KinectSettings"]

log = logging.getLogger(__name__)

SourceName = Literal["k4abt", "k4abt-json", "k4abt-csv", "replay", "sim"]


class KinectSettings(ServiceSettings):
    service: Literal["kinect"] = "kinect"
    name: str = "kinect_top"
    sensor_id: SensorId = "top"
    rate_hz: float = Field(default=30.0, gt=0.0, le=120.0)
    source: SourceName = "sim"
    sim: sim_source.Settings = Field(default_factory=sim_source.Settings)
    replay: replay_source.Settings = Field(default_factory=replay_source.Settings)
    k4abt_json: json_source.Settings = Field(default_factory=json_source.Settings)
    k4abt_csv: csv_source.Settings = Field(default_factory=csv_source.Settings)
    k4abt: live_source.Settings = Field(default_factory=live_source.Settings)
    receiver: ReceiverParams = Field(default_factory=ReceiverParams)

    @model_validator(mode="after")
    def _real_needs_hardware(self) -> KinectSettings:
        spec = source_spec(self.source)
        if self.deployment == "real" and spec.kind != "hardware":
            live = ", ".join(n for n, s in SOURCES.items() if s.kind == "hardware")
            raise ValueError(
                f"a real deployment needs a live sensor: source = {self.source!r} is a "
                f"{spec.kind}; use source = {live!r}"
            )
        return self

    def source_settings(self) -> Any:
        """The settings table of the chosen source."""
        return getattr(self, self.source.replace("-", "_"))

    def simulated_parts(self) -> list[str]:
        return [f"source {self.source}"] if source_spec(self.source).kind == "simulation" else []

    def preflight(self) -> None:
        preflight_adapter(source_spec(self.source), self.source_settings())


class KinectService:
    def __init__(self, settings: KinectSettings, bus: Bus) -> None:
        self.name = settings.name
        self.rate_hz = settings.rate_hz
        self.settings = settings
        ctx = SourceContext(sensor_id=settings.sensor_id, receiver=settings.receiver, bus=bus)
        try:
            self.source = open_frame_source(settings.source, settings.source_settings(), ctx)
        except (SourceUnavailable, ValueError) as exc:
            raise ServiceStartError(f"{settings.name}: {exc}") from None
        self.pub = bus.publisher(key(SENSOR_BODY, sensor_id=settings.sensor_id), BodyFrame)
        self.published = 0
        self.with_body = 0
        self._period_ns = round(1e9 / settings.rate_hz)

    def step(self, now_ns: int) -> None:
        self._publish(self._poll(now_ns))
        if isinstance(self.source, KnowsDueTimes):
            # A frame due before the next tick goes out on its instant: two services replaying
            # a synchronised pair then publish within a fraction of a millisecond of each other.
            due = self.source.next_due_ns()
            if due is not None and due - now_ns < self._period_ns:
                wait_s = (due - time.time_ns()) / 1e9
                if wait_s > 0:
                    time.sleep(wait_s)
                self._publish(self._poll(time.time_ns()))

    def _poll(self, now_ns: int) -> list[BodyFrame]:
        try:
            return self.source.poll(now_ns)
        except SourceFailed as exc:
            # one line and exit status 1: systemd restarts the service (a replugged Kinect)
            raise SystemExit(f"handover run: {self.name}: {exc}") from None

    def _publish(self, frames: list[BodyFrame]) -> None:
        for f in frames:
            self.pub.put(f)
            self.published += 1
            self.with_body += f.body is not None

    def health(self) -> tuple[str, str, dict[str, float]]:
        frac = self.with_body / self.published if self.published else 0.0
        gauges = {"frames": float(self.published), "body_fraction": frac}
        # what a source counts on its own (the live one: captures dropped, bodies rejected...)
        counters: dict[str, int] = getattr(self.source, "counters", {})
        gauges.update({f"source_{k}": float(v) for k, v in counters.items()})
        return "ok", f"{self.settings.source} source, sensor {self.settings.sensor_id}", gauges

    def close(self) -> None:
        self.source.close()


def run(settings: KinectSettings, bus: Bus, stop: threading.Event) -> None:
    run_service(KinectService(settings, bus), bus, stop, simulated=settings.simulated_parts())


register_service(
    "kinect",
    KinectSettings,
    run,
    instances={
        "kinect_top": {"sensor_id": "top"},
        "kinect_bottom": {"sensor_id": "bottom"},
    },
)

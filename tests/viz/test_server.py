"""The view's server: which channels exist before a viewer connects."""

from __future__ import annotations

from handover.cli.look import CELL_SENSORS
from handover.services.fusion import FusionSettings
from handover.tools.procs import free_port
from handover.viz.scene import JSON_SCHEMAS, SCENE_TOPICS, TOPIC_TF
from handover.viz.server import VizServer


def test_the_sensors_skeleton_channels_exist_before_any_viewer() -> None:
    with VizServer("127.0.0.1", free_port(), skeleton_sensors=("top", "bottom", "side")) as s:
        assert set(s.channels.topics) == {
            TOPIC_TF,
            *SCENE_TOPICS,
            *JSON_SCHEMAS,
            "/skeleton/top",
            "/skeleton/bottom",
            "/skeleton/side",
        }
        assert s.channels.sent == {}  # declared, nothing sent yet


def test_the_view_assumes_the_fusions_default_sensors() -> None:
    assert FusionSettings.model_fields["sensor_ids"].default == CELL_SENSORS

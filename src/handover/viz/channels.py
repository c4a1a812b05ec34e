"""The foxglove-sdk channels the scene goes out on: typed (protobuf) and JSON, per topic.

A channel reaches the sinks of its :class:`foxglove.Context` (the WebSocket server, an MCAP
writer); a message logged while a channel has no sink is dropped by the SDK, which is why the
scene re-sends its static parts.
"""

from __future__ import annotations

from collections import Counter

import foxglove
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import FrameTransforms, SceneUpdate

from handover.viz.scene import JSON_SCHEMAS, SCENE_TOPICS, TOPIC_TF, Out, skeleton_topic

__all__ = ["FoxgloveChannels"]


class FoxgloveChannels:
    """One channel per topic on ``context``, made on first use (a new sensor's skeleton
    topic) or up front for the topics that always exist (so a viewer can subscribe at once).
    ``sent`` counts the messages logged per topic."""

    def __init__(self, context: foxglove.Context) -> None:
        self._context = context
        self._scene: dict[str, SceneUpdateChannel] = {}
        self._tf: dict[str, FrameTransformsChannel] = {}
        self._json: dict[str, foxglove.Channel] = {}
        self.sent: Counter[str] = Counter()

    def declare_fixed(self, skeleton_sensors: tuple[str, ...] = ()) -> None:
        """Advertise ``/tf``, the scene topics, the JSON topics and the skeletons of
        ``skeleton_sensors`` before anything is sent.

        A channel made while a viewer is connected can lose that viewer: foxglove-sdk
        advertised one and then answered the viewer's prompt subscribe with "unknown channel"
        (seen once in CI, for ``/skeleton/top``: that viewer saw no top skeleton for the whole
        run). Channels that exist before the viewer connects come in its first batch."""
        self._tf_channel(TOPIC_TF)
        for topic in SCENE_TOPICS:
            self._scene_channel(topic)
        for sensor_id in skeleton_sensors:
            self._scene_channel(skeleton_topic(sensor_id))
        for topic in JSON_SCHEMAS:
            self._json_channel(topic)

    @property
    def topics(self) -> tuple[str, ...]:
        """Every topic that has a channel now."""
        return (*self._tf, *self._scene, *self._json)

    def _scene_channel(self, topic: str) -> SceneUpdateChannel:
        ch = self._scene.get(topic)
        if ch is None:
            ch = self._scene[topic] = SceneUpdateChannel(topic, context=self._context)
        return ch

    def _tf_channel(self, topic: str) -> FrameTransformsChannel:
        ch = self._tf.get(topic)
        if ch is None:
            ch = self._tf[topic] = FrameTransformsChannel(topic, context=self._context)
        return ch

    def _json_channel(self, topic: str) -> foxglove.Channel:
        ch = self._json.get(topic)
        if ch is None:
            schema = JSON_SCHEMAS.get(topic)
            if schema is None:
                raise KeyError(
                    f"no JSON schema for topic {topic!r}; JSON topics: {', '.join(JSON_SCHEMAS)}"
                )
            ch = self._json[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding="json", context=self._context
            )
        return ch

    def log(self, out: Out) -> None:
        msg = out.message
        if isinstance(msg, SceneUpdate):
            self._scene_channel(out.topic).log(msg, log_time=out.log_ns)
        elif isinstance(msg, FrameTransforms):
            self._tf_channel(out.topic).log(msg, log_time=out.log_ns)
        else:
            self._json_channel(out.topic).log(msg, log_time=out.log_ns)
        self.sent[out.topic] += 1

    def log_all(self, outs: list[Out]) -> None:
        for out in outs:
            self.log(out)

    def close(self) -> None:
        for scene in self._scene.values():
            scene.close()
        for tf in self._tf.values():
            tf.close()
        for js in self._json.values():
            js.close()

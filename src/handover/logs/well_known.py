"""Names that appear inside our MCAP files."""

from __future__ import annotations

__all__ = [
    "LIBRARY",
    "MESSAGE_ENCODING_JSON",
    "MESSAGE_ENCODING_MSGPACK",
    "METADATA_RECORDING",
    "PROFILE",
    "SCHEMA_ENCODING_JSONSCHEMA",
]

#: The ``profile`` field of the MCAP header: none of the registry's profiles apply.
PROFILE = ""
LIBRARY = "handover-recorder"
#: Wire bytes exactly as they crossed zenoh.
MESSAGE_ENCODING_MSGPACK = "msgpack"
#: Produced by ``handover export --json`` for Foxglove, which does not decode msgpack.
MESSAGE_ENCODING_JSON = "json"
SCHEMA_ENCODING_JSONSCHEMA = "jsonschema"
#: Metadata record written at the start of every recording.
METADATA_RECORDING = "handover.recording"

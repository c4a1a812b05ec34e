"""Convert a msgpack log to a JSON-encoded one (Foxglove does not decode msgpack)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from handover import codec
from handover.logs.mcap_io import LogWriter, ReadReport, iter_log
from handover.logs.registry import decode_payload
from handover.logs.well_known import MESSAGE_ENCODING_JSON

__all__ = ["ExportStats", "export_json"]


@dataclass
class ExportStats:
    written: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    truncated: bool = False


def export_json(src: Path, dst: Path) -> ExportStats:
    if src.resolve() == dst.resolve():
        raise ValueError("export needs a different output file than its input")
    stats = ExportStats()
    report = ReadReport()
    with LogWriter(
        dst, message_encoding=MESSAGE_ENCODING_JSON, metadata={"exported_from": str(src)}
    ) as out:
        for rec in iter_log(src, report=report):
            try:
                msg = decode_payload(rec.schema_name, rec.message_encoding, rec.data)
            except (KeyError, codec.DecodeError) as exc:
                reason = type(exc).__name__
                stats.skipped[reason] = stats.skipped.get(reason, 0) + 1
                continue
            out.write(rec.key, codec.to_json_bytes(msg), rec.log_ns, rec.publish_ns)
            stats.written += 1
    stats.truncated = report.truncated
    return stats

"""MCAP logs (DESIGN §8): a writer for JSON/raw channels with schemas, and a tolerant reader.

Topic = Zenoh key; ``log_time`` = run epoch + simulation time (ns); JSON channels use
``message_encoding: json`` with ``jsonschema`` schemas named ``uavlink.<Type>``. Files are
chunked and zstd-compressed; the summary and indexes are written on close.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from uavlink import __version__
from uavlink.messages import PAYLOAD_TYPES, encode, schema_bytes, schema_name

__all__ = [
    "RUN_METADATA",
    "LogMessage",
    "LogWriter",
    "payload_type",
    "read_messages",
    "read_run_metadata",
    "run_metadata",
    "sim_time_ns",
]

RUN_METADATA = "uavlink.run"
_TYPES_BY_NAME = {schema_name(t): t for t in PAYLOAD_TYPES}


def sim_time_ns(t_s: float) -> int:
    """Simulation seconds → integer nanoseconds (rounded, not truncated)."""
    return round(t_s * 1e9)


class LogWriter:
    """Writes one run's MCAP file. Channels are registered on first use of a topic.

    ``epoch_ns`` is added to every simulation time to make ``log_time``; it is recorded in
    the ``uavlink.run`` metadata. ``chunk_size`` bounds what a crash can lose.
    """

    def __init__(
        self, path: str | Path, *, epoch_ns: int | None = None, chunk_size: int = 256 * 1024
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.epoch_ns = time.time_ns() if epoch_ns is None else epoch_ns
        self._stream: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"uavlink {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.message_count = 0
        self._closed = False

    def _schema_id(self, payload_type: type[msgspec.Struct]) -> int:
        name = schema_name(payload_type)
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(
                name=name, encoding="jsonschema", data=schema_bytes(payload_type)
            )
        return self._schemas[name]

    def channel(self, topic: str, payload_type: type[msgspec.Struct]) -> int:
        """Channel id of a JSON topic carrying ``payload_type``."""
        channel_id = self._channels.get(topic)
        if channel_id is None:
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self._schema_id(payload_type)
            )
            self._channels[topic] = channel_id
        return channel_id

    def write_raw(
        self, channel_id: int, t_s: float, data: bytes, publish_time_ns: int | None = None
    ) -> None:
        """One message of simulation time ``t_s`` on a registered channel."""
        log_time = self.epoch_ns + sim_time_ns(t_s)
        seq = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = seq + 1
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time,
            data=data,
            publish_time=log_time if publish_time_ns is None else publish_time_ns,
            sequence=seq,
        )
        self.message_count += 1

    def write(self, topic: str, payload: msgspec.Struct, t_s: float) -> None:
        """Encode ``payload`` as JSON on ``topic`` at simulation time ``t_s``."""
        self.write_raw(self.channel(topic, type(payload)), t_s, encode(payload))

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name=name, data=values)

    def attachment(self, name: str, media_type: str, data: bytes) -> None:
        self._writer.add_attachment(
            create_time=time.time_ns(),
            log_time=self.epoch_ns,
            name=name,
            media_type=media_type,
            data=data,
        )

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._stream.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_metadata(
    *,
    scenario_name: str,
    scenario_text: str,
    seed: int,
    engine: str,
    swarm: str,
    epoch_ns: int,
    **extra: Any,
) -> dict[str, str]:
    """The ``uavlink.run`` metadata record (all values strings, as MCAP requires)."""
    values = {
        "scenario": scenario_name,
        "scenario_text": scenario_text,
        "seed": str(seed),
        "engine": engine,
        "swarm": swarm,
        "software_version": __version__,
        "epoch_ns": str(epoch_ns),
    }
    values.update({k: v if isinstance(v, str) else json.dumps(v) for k, v in extra.items()})
    return values


@dataclass(frozen=True, slots=True)
class LogMessage:
    topic: str
    schema: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def read_messages(path: str | Path, topics: list[str] | None = None) -> Iterator[LogMessage]:
    """Messages of a log in log-time order (all topics, or those listed)."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            yield LogMessage(
                topic=channel.topic,
                schema=schema.name if schema is not None else "",
                log_time_ns=message.log_time,
                publish_time_ns=message.publish_time,
                data=message.data,
            )


def read_run_metadata(path: str | Path) -> dict[str, str]:
    """The ``uavlink.run`` metadata of a log (empty if absent)."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        for record in reader.iter_metadata():
            if record.name == RUN_METADATA:
                return dict(record.metadata)
    return {}


def payload_type(schema: str) -> type[msgspec.Struct] | None:
    """The payload type of a ``uavlink.<Type>`` schema name."""
    return _TYPES_BY_NAME.get(schema)

"""Writing and reading formation-fleet recordings (MCAP files).

Layout of a recording written by `RecordingWriter`:

- one channel per Zenoh key, topic = the key itself (e.g. ``fleet/<run>/plant/truth``),
  message encoding "json", the payload exactly as it travelled on the wire; the channel's
  schema is the pydantic JSON schema of the key's message type (schema encoding
  "jsonschema", name "fleet.<Model>"); channel metadata holds ``key`` and ``category``;
- derived visual channels (``/scene``, ``/plot/...``), JSON with their own schemas;
- log_time = the message's simulated stamp [ns of simulated time] (a message without one:
  the newest stamp before it; recorder.log_clock), or with the recorder's `--log-time wall`
  the wall-clock receive time [ns since the Unix epoch]; publish_time = the simulated stamp
  [ns] (the stamp itself stays in the payload);
- metadata "scenario" {"json": resolved scenario JSON}, also attached as ``scenario.json``;
  metadata "run" {"run": id}; at a normal finish metadata "recording" with the simulated time
  range, counts, the kind of log time and the wall-clock range of the messages received
  (`log_time`, `wall_start_ns`, `wall_end_ns`), so a reader need not scan the file.

The writer closes a chunk when it is full (`chunk_size`) and at least every `flush_s` of
wall time, and hands it to the OS right away: a recorder killed mid-run (SIGKILL, OOM) leaves
a file whose every complete chunk is readable, with at most `flush_s` of data lost. Such a
file has no summary and no footer: mcap's `make_reader(f).iter_messages()` raises on it, a
`mcap.stream_reader.StreamReader` yields every record up to the cut (then raises), and
`read_recording` reads a finalised file through its summary and recovers a cut-off one
(possibly ending in a partial record) by streaming it: `finalised` False, the simulated
range of what was recovered, `note` saying where it stopped.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from pydantic import ValidationError

from fleet.errors import RecordingError, ScenarioError
from fleet.scenario import Scenario, scenario_from_json
from fleet.wire.messages import Message
from recorder.mcap_layout import (
    DERIVED_CATEGORY,
    MCAP_MAGIC,
    MODEL_BY_SCHEMA,
    MODEL_OF,
    PART_SUFFIX,
    SCHEMA_PREFIX,
    UNKNOWN_CATEGORY,
    part_path,
    sim_ns,
)
from recorder.mcap_write import RecordingWriter

# ============================================================================ reading


@dataclass(frozen=True)
class ChannelInfo:
    """One channel of a recording: topic, schema name, category and message count."""

    topic: str
    schema: str
    category: str
    count: int
    message_encoding: str = "json"


@dataclass(frozen=True)
class RawMessage:
    """One recorded message: topic, log time [ns wall], publish time [ns sim], bytes."""

    topic: str
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class Recording:
    """What a recording holds. `finalised` is false for a file without summary/footer (its
    content was recovered by streaming up to the first unreadable record: `note` says why).

    Times: `log_start_ns`/`log_end_ns` the range of log times [ns] (simulated or wall:
    metadata "recording" `log_time`); `sim_start_s`/`sim_end_s` simulated stamps [s] of
    the fleet messages (None if unknown); `wall_duration_s` from the wall-clock range the
    recorder kept (the log times' range in a recording without it)."""

    path: Path
    finalised: bool
    channels: dict[str, ChannelInfo]
    log_start_ns: int
    log_end_ns: int
    sim_start_s: float | None
    sim_end_s: float | None
    metadata: dict[str, dict[str, str]]
    attachments: list[str]
    note: str = ""
    _messages: list[RawMessage] | None = field(default=None, repr=False)
    _schema_data: dict[str, bytes] = field(default_factory=dict, repr=False)

    @property
    def message_count(self) -> int:
        return sum(c.count for c in self.channels.values())

    @property
    def counts_by_category(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for c in self.channels.values():
            out[c.category] = out.get(c.category, 0) + c.count
        return out

    @property
    def wall_duration_s(self) -> float:
        if self.message_count == 0:
            return 0.0
        info = self.metadata.get("recording", {})
        lo, hi = info.get("wall_start_ns", ""), info.get("wall_end_ns", "")
        if lo.isdigit() and hi.isdigit():
            return (int(hi) - int(lo)) / 1e9
        kind = info.get("log_time") or self.metadata.get("run", {}).get("log_time", "wall")
        if kind != "wall":
            return 0.0  # simulated log times say nothing of the wall
        return (self.log_end_ns - self.log_start_ns) / 1e9

    @property
    def sim_duration_s(self) -> float | None:
        if self.sim_start_s is None or self.sim_end_s is None:
            return None
        return self.sim_end_s - self.sim_start_s

    @property
    def run(self) -> str | None:
        return self.metadata.get("run", {}).get("run")

    @property
    def scenario_json(self) -> str | None:
        return self.metadata.get("scenario", {}).get("json")

    def scenario(self) -> Scenario | None:
        """The resolved scenario recorded with the run (None if absent)."""
        text = self.scenario_json
        if text is None:
            return None
        try:
            return scenario_from_json(text, source=f"{self.path} (scenario metadata)")
        except ScenarioError as exc:
            raise RecordingError(f"{self.path}: recorded scenario is invalid: {exc}") from exc

    @property
    def scenario_name(self) -> str | None:
        text = self.scenario_json
        if text is None:
            return None
        try:
            name = json.loads(text).get("name")
        except (ValueError, AttributeError):
            return None
        return name if isinstance(name, str) else None

    def topics(self, category: str | None = None) -> list[str]:
        """Topics, all or of one category (a `fleet.wire.keys.Category` value or "derived")."""
        return [t for t, c in self.channels.items() if category is None or c.category == category]

    # -- messages --------------------------------------------------------------------------
    def iter_raw(self, topics: list[str] | None = None) -> Iterator[RawMessage]:
        """Recorded messages in file order (= receive order), optionally of some topics."""
        wanted = None if topics is None else set(topics)
        if self._messages is not None:
            for m in self._messages:
                if wanted is None or m.topic in wanted:
                    yield m
            return
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                for _schema, channel, msg in reader.iter_messages(
                    topics=None if wanted is None else sorted(wanted), log_time_order=False
                ):
                    yield RawMessage(channel.topic, msg.log_time, msg.publish_time, msg.data)
        except (OSError, McapError, ValueError) as exc:
            raise RecordingError(f"{self.path}: cannot read messages: {exc}") from exc

    def iter_messages(
        self, *, topic: str | None = None, category: str | None = None
    ) -> Iterator[tuple[str, Message]]:
        """(topic, decoded fleet message) for the fleet channels of `topic` or `category`
        (default: all fleet channels). Raises RecordingError on a message that does not
        decode into its model."""
        selected = [
            t
            for t, c in self.channels.items()
            if c.schema in MODEL_BY_SCHEMA
            and (topic is None or t == topic)
            and (category is None or c.category == category)
        ]
        if not selected:
            return
        models = {t: MODEL_BY_SCHEMA[self.channels[t].schema] for t in selected}
        for raw in self.iter_raw(selected):
            model = models[raw.topic]
            try:
                yield raw.topic, model.model_validate_json(raw.data)
            except ValidationError as exc:
                raise RecordingError(
                    f"{self.path}: bad {model.__name__} message on {raw.topic}: {exc}"
                ) from exc

    def iter_json(self, topic: str) -> Iterator[tuple[int, Any]]:
        """(log_time ns, parsed JSON) of a derived channel such as "/scene"."""
        for raw in self.iter_raw([topic]):
            yield raw.log_time, json.loads(raw.data)

    def schema_text(self, topic: str) -> bytes | None:
        """The schema data of a topic's channel (None without schema)."""
        if topic not in self.channels:
            return None
        return self._schema_data.get(self.channels[topic].schema)


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Open a recording. Raises RecordingError (naming the file) if it is missing, not an
    MCAP file, or holds nothing readable; a cut-off file is recovered (finalised=False).
    When `path` is missing but `path.part` is there (a writer that never finished,
    recorder.mcap_write), that one is read: finalised=False, its note says so."""
    p = Path(path)
    part = part_path(p)
    if not p.exists() and part.exists():
        left = read_recording(part)
        left.finalised = False  # whatever it holds, it was never renamed into place
        left.note = (f"not finalised: the recorder did not finish, {part.name} left "
                     f"({left.note or 'whole up to its footer'})")
        return left
    try:
        size = p.stat().st_size
        with open(p, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
            f.seek(max(0, size - len(MCAP_MAGIC)))
            tail = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise RecordingError(f"cannot open recording {p}: {exc.strerror or exc}") from exc
    if head != MCAP_MAGIC:
        raise RecordingError(f"{p}: not an MCAP file (bad magic; {size} bytes)")
    if tail == MCAP_MAGIC and size > 2 * len(MCAP_MAGIC):
        rec = _read_finalised(p)
        if rec is not None:
            return rec
    return _read_streaming(p, size)


def _read_finalised(p: Path) -> Recording | None:
    """Read through the summary; None if the summary is missing or unusable."""
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = [a.name for a in reader.iter_attachments()]
    except (OSError, McapError, ValueError, EOFError) as exc:
        raise RecordingError(f"{p}: cannot read the MCAP summary: {exc}") from exc
    stats = summary.statistics
    channels, schema_data = _channel_infos(
        summary.channels, summary.schemas,
        {cid: int(n) for cid, n in stats.channel_message_counts.items()},
    )
    info = metadata.get("recording", {})
    sim_lo = _float_or_none(info.get("sim_start_s"))
    sim_hi = _float_or_none(info.get("sim_end_s"))
    rec = Recording(
        path=p,
        finalised=True,
        channels=channels,
        log_start_ns=int(stats.message_start_time),
        log_end_ns=int(stats.message_end_time),
        sim_start_s=sim_lo,
        sim_end_s=sim_hi,
        metadata=metadata,
        attachments=attachments,
    )
    rec._schema_data = schema_data
    if "recording" not in metadata:
        # Finalised by something else than RecordingWriter.finish: scan for the sim range.
        rec.sim_start_s, rec.sim_end_s = _sim_range(rec.iter_raw(rec.topics()), channels)
    return rec


def _read_streaming(p: Path, size: int) -> Recording:
    """Recover a cut-off file: stream records until the first unreadable one."""
    schemas: dict[int, Schema] = {}
    chans: dict[int, Channel] = {}
    messages: list[RawMessage] = []
    metadata: dict[str, dict[str, str]] = {}
    attachments: list[str] = []
    note = "not finalised (no summary/footer)"
    try:
        with open(p, "rb") as f:
            reader = StreamReader(f, skip_magic=False, validate_crcs=False)
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    chans[record.id] = record
                elif isinstance(record, McapMessage):
                    ch = chans.get(record.channel_id)
                    if ch is not None:
                        messages.append(
                            RawMessage(ch.topic, record.log_time, record.publish_time, record.data)
                        )
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    attachments.append(record.name)
    except Exception as exc:  # a cut-off record surfaces as many exception types
        note = f"not finalised; stopped at an unreadable record ({type(exc).__name__}: {exc})"
    if not chans and not messages and not metadata:
        raise RecordingError(f"{p}: no readable MCAP records ({size} bytes); {note}")
    counts: dict[int, int] = {}
    by_topic = {c.topic: cid for cid, c in chans.items()}
    for m in messages:
        cid = by_topic[m.topic]
        counts[cid] = counts.get(cid, 0) + 1
    channels, schema_data = _channel_infos(chans, schemas, counts)
    sim_lo, sim_hi = _sim_range(iter(messages), channels)
    rec = Recording(
        path=p,
        finalised=False,
        channels=channels,
        log_start_ns=min((m.log_time for m in messages), default=0),
        log_end_ns=max((m.log_time for m in messages), default=0),
        sim_start_s=sim_lo,
        sim_end_s=sim_hi,
        metadata=metadata,
        attachments=attachments,
        note=note,
        _messages=messages,
    )
    rec._schema_data = schema_data
    return rec


def _channel_infos(
    chans: dict[int, Any], schemas: dict[int, Any], counts: dict[int, int]
) -> tuple[dict[str, ChannelInfo], dict[str, bytes]]:
    """ChannelInfo by topic and schema bytes by name, from MCAP channel and schema records
    (of a summary, or collected while scanning a file that has none) and message counts."""
    channels: dict[str, ChannelInfo] = {}
    schema_data: dict[str, bytes] = {}
    for cid, ch in chans.items():
        sch = schemas.get(ch.schema_id)
        if sch is not None:
            schema_data[sch.name] = sch.data
        channels[ch.topic] = ChannelInfo(
            topic=ch.topic,
            schema=sch.name if sch is not None else "",
            category=ch.metadata.get("category", UNKNOWN_CATEGORY),
            count=counts.get(cid, 0),
            message_encoding=ch.message_encoding,
        )
    return channels, schema_data


def _sim_range(
    msgs: Iterator[RawMessage], channels: dict[str, ChannelInfo]
) -> tuple[float | None, float | None]:
    lo, hi = math.inf, -math.inf
    for m in msgs:
        ch = channels.get(m.topic)
        if ch is None or ch.schema not in MODEL_BY_SCHEMA:
            continue
        t = m.publish_time / 1e9
        lo, hi = min(lo, t), max(hi, t)
    if lo > hi:
        return None, None
    return lo, hi


def _float_or_none(text: str | None) -> float | None:
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        return None


__all__ = ["DERIVED_CATEGORY", "MCAP_MAGIC", "MODEL_BY_SCHEMA", "MODEL_OF", "PART_SUFFIX",
           "SCHEMA_PREFIX", "UNKNOWN_CATEGORY", "ChannelInfo", "RawMessage", "Recording",
           "RecordingWriter", "part_path", "read_recording", "sim_ns"]

"""Writing a formation-fleet recording (the layout: recorder.mcap_io's docstring).

The file is written as ``<path>.part`` and renamed to ``<path>`` once its summary and
footer are written (`RecordingWriter.finish`), so ``run.mcap`` is always a finalised
recording: a writer that was killed, crashed or met a full disk leaves ``run.mcap.part``,
which `read_recording` recovers (finalised False) and reads in place of a missing
``run.mcap``."""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import pydantic_core
from mcap.writer import CompressionType
from pydantic import BaseModel

from fleet.errors import RecordingError
from fleet.wire.keys import Keys, category_of
from recorder.log_clock import LogTime
from recorder.mcap_fast import FastWriter
from recorder.mcap_layout import (
    DERIVED_CATEGORY,
    MODEL_OF,
    SCHEMA_PREFIX,
    UNKNOWN_CATEGORY,
    part_path,
    sim_ns,
)
from recorder.ros2_cmd import CATEGORY as ROS2_CMD
from recorder.ros2_cmd import CdrChannel


class RecordingWriter:
    """Writes one run's MCAP file. Not thread-safe: one thread owns it.

    `path` is created (parent directories too); `scenario_json` is the resolved scenario
    text (recorded as metadata and attachment), `run` the run id (classifies keys);
    chunk_size [bytes, uncompressed]; flush_s: the longest a written message waits in the
    chunk in progress [s, wall] (0: every message ends a chunk); log_time: what the log
    times its callers pass are, "wall" or "sim" (recorded in metadata "run"); cdr: keys
    whose payloads are ROS 2 CDR and the channel each goes to (recorder.ros2_cmd)."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        run: str,
        scenario_json: str | None = None,
        chunk_size: int = 1024 * 1024,
        created_ns: int = 0,
        flush_s: float = 1.0,
        log_time: LogTime = "wall",
        cdr: Mapping[str, CdrChannel] | None = None,
    ) -> None:
        if not (flush_s >= 0 and math.isfinite(flush_s)):
            raise RecordingError(f"flush_s = {flush_s}: must be finite and >= 0 [s]")
        self.path = Path(path)  # where the finalised file ends up
        self.part = part_path(self.path)  # where it is written until then
        self.flush_s = flush_s
        self.keys = Keys(run)
        self.log_time: LogTime = log_time
        self.cdr = dict(cdr or {})  # logged ROS 2 command keys -> their channels
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._stream: IO[bytes] = open(self.part, "wb")  # noqa: SIM115 - closed in close()
            # an older run's recording here would be taken for this one's until the rename
            self.path.unlink(missing_ok=True)
        except OSError as exc:
            raise RecordingError(f"cannot create recording {self.part}: {exc}") from exc
        self._writer = FastWriter(self._stream, chunk_size=chunk_size,
                                  compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="formation-fleet recorder")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._key_channels: dict[str, tuple[int, str]] = {}
        # every fleet model's JSON schema, made now (pydantic takes milliseconds per model:
        # at the first message of each kind, that was in the middle of the run)
        self._schema_bytes = {SCHEMA_PREFIX + m.__name__: json.dumps(m.model_json_schema())
                              .encode() for m in MODEL_OF.values()}
        self._seq: dict[int, int] = {}
        self.counts: dict[str, list[int]] = {}  # category -> [messages, bytes]
        self.sim_range: list[float] = [math.inf, -math.inf]  # [s] of simulated time
        self.finished = False
        self.written = 0  # messages added (fleet and derived)
        self._pending = 0  # of them, in the chunk in progress (not in the file yet)
        self._oldest_ns = 0  # when the oldest of those was added [monotonic ns]
        # what the callers' log times are (recorder.log_clock), said up front so that a
        # recording cut off before its "recording" metadata still tells
        self._writer.add_metadata("run", {"run": run, "log_time": log_time})
        if scenario_json is not None:
            self._writer.add_metadata("scenario", {"json": scenario_json})
            self._writer.add_attachment(
                create_time=created_ns,
                log_time=created_ns,
                name="scenario.json",
                media_type="application/json",
                data=scenario_json.encode(),
            )

    # -- registration ----------------------------------------------------------------------
    def schema(self, name: str, data: bytes, encoding: str = "jsonschema") -> int:
        """Id of the schema `name` (registered on first use)."""
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._writer.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = sid
        return sid

    def channel(self, topic: str, schema_id: int, metadata: dict[str, str] | None = None,
                encoding: str = "json") -> int:
        """Id of the channel `topic` (registered on first use with `schema_id` and message
        `encoding`)."""
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._writer.register_channel(
                topic=topic,
                message_encoding=encoding,
                schema_id=schema_id,
                metadata=dict(metadata or {}),
            )
            self._channels[topic] = cid
        return cid

    def _key_channel(self, key: str) -> tuple[int, str]:
        """(channel id, category name) of a fleet key, registered on first use."""
        known = self._key_channels.get(key)
        if known is not None:
            return known
        cat = category_of(self.keys, key)
        name = str(cat) if cat is not None else UNKNOWN_CATEGORY
        sid = 0
        if cat is not None:
            model = MODEL_OF[cat]
            name_s = SCHEMA_PREFIX + model.__name__
            sid = self._schemas.get(name_s) or self.schema(name_s, self._schema_bytes[name_s])
        known = self._key_channels[key] = (self.channel(key, sid, {"key": key,
                                                                   "category": name}), name)
        return known

    # -- writing ---------------------------------------------------------------------------
    def write_sample(self, key: str, payload: bytes, log_ns: int, stamp_s: float | None) -> str:
        """Record one wire message of `key`; `stamp_s` is its simulated stamp [s] (None when
        it could not be read: publish_time is then 0). Returns its category."""
        pub = 0 if stamp_s is None else sim_ns(stamp_s)
        ros = self.cdr.get(key)
        if ros is not None:  # a command ros2_bridge sent, as CDR on the robot's topic
            self.write_cdr(ros.topic, ros.type_name, ros.msgdef, payload, log_ns, pub,
                           ROS2_CMD)
            return ROS2_CMD
        cid, cat = self._key_channel(key)
        if stamp_s is not None and math.isfinite(stamp_s):
            self.sim_range[0] = min(self.sim_range[0], stamp_s)
            self.sim_range[1] = max(self.sim_range[1], stamp_s)
        self._add(cid, log_ns, pub, payload, cat)
        return cat

    def write_json(
        self,
        topic: str,
        schema_name: str,
        schema_data: bytes,
        obj: Any,
        log_ns: int,
        publish_ns: int,
    ) -> None:
        """Record a derived JSON message `obj` on `topic` with the given schema."""
        sid = self.schema(schema_name, schema_data)
        cid = self.channel(topic, sid, {"category": DERIVED_CATEGORY})
        # pydantic_core's Rust encoder: several times faster than json.dumps on scene dicts.
        # Non-finite floats become null (valid JSON; a view never needs them).
        data = pydantic_core.to_json(obj, inf_nan_mode="null")
        self._add(cid, log_ns, publish_ns, data, DERIVED_CATEGORY)

    def write_cdr(self, topic: str, type_name: str, msgdef: str, data: bytes, log_ns: int,
                  publish_ns: int, category: str) -> None:
        """Record a ROS 2 message: CDR `data` on `topic`, schema `type_name` (ros2msg text
        `msgdef`), counted under `category`."""
        sid = self.schema(type_name, msgdef.encode(), encoding="ros2msg")
        cid = self.channel(topic, sid, {"category": category}, encoding="cdr")
        self._add(cid, log_ns, publish_ns, data, category)

    def write_model(self, key: str, msg: BaseModel, log_ns: int) -> None:
        """Record a fleet message object as if it had been received on `key`."""
        stamp = getattr(msg, "stamp", None)
        self.write_sample(key, msg.model_dump_json().encode(), log_ns, stamp)

    def _add(self, cid: int, log_ns: int, pub_ns: int, data: bytes, cat: str) -> None:
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._writer.add_message(
            channel_id=cid, log_time=log_ns, data=data, publish_time=pub_ns, sequence=seq
        )
        slot = self.counts.setdefault(cat, [0, 0])
        slot[0] += 1
        slot[1] += len(data)
        self.written += 1
        if self._pending == 0:
            self._oldest_ns = time.monotonic_ns()
        self._pending += 1
        self.maybe_flush()

    def maybe_flush(self) -> bool:
        """End the chunk in progress and hand the file's bytes to the OS if its oldest
        message has waited `flush_s` (call it also when idle: nothing arrives then to
        trigger it). Returns True if it flushed."""
        if self._pending == 0 or self.finished:
            return False
        if time.monotonic_ns() - self._oldest_ns < self.flush_s * 1e9:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """End the chunk in progress and write everything to the OS (not fsync: a killed
        process loses nothing the kernel has; a lost machine is out of scope)."""
        self._writer.flush()
        self._pending = 0

    # -- end -------------------------------------------------------------------------------
    def finish(self, extra: dict[str, str] | None = None) -> None:
        """Write the "recording" metadata, the summary and the footer, close the file and
        rename it from `part` to `path` (only a whole file gets the name: an OSError here,
        e.g. no space, leaves `part`). Idempotent."""
        if self.finished:
            return
        self.finished = True
        try:
            lo, hi = self.sim_range
            info = {
                "sim_start_s": repr(lo) if math.isfinite(lo) else "",
                "sim_end_s": repr(hi) if math.isfinite(hi) else "",
                "counts": json.dumps(self.counts, sort_keys=True),
            }
            info.update(extra or {})
            self._writer.add_metadata("recording", info)
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())  # the rename must not outrun the bytes
        finally:
            with contextlib.suppress(OSError):  # already raising: the close adds nothing
                self._stream.close()
        os.replace(self.part, self.path)

    def close_unfinished(self) -> None:
        """Close without a summary, leaving `part` (only for tests that need a cut-off
        file)."""
        self.finished = True
        self._stream.close()

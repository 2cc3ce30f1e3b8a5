"""mcap's Writer with a cheaper `add_message` (the recorder's per-message path).

mcap's own `Writer.add_message` builds a `Message` record object and writes it field by
field (seven calls, each a `struct.pack` and a BytesIO write, then a seek back to patch the
length): measured about 40 % of the recorder's CPU per message (cProfile of a paper_s1
run's messages replayed through `Recorder.handle`, BENCHMARKS.md "Recording overhead").
`FastWriter.add_message` writes the same bytes with one `struct.pack` into the chunk in
progress and books the same statistics and message index, so the file is identical
record for record (tests/unit/test_mcap_io.py reads both back through mcap's reader).

It reaches into the Writer's private state (name-mangled attributes of mcap 1.x, listed by
`missing_private`); where that state is not as expected, it keeps mcap's own add_message.
pyproject.toml bounds mcap to the minor versions this was checked on (`<1.7`), and
tests/unit/test_mcap_fast.py fails when the state moves or the bytes differ. mcap's public
Writer is kept out because it costs notably more: 9.2 against 5.5 CPU us a message, paired
ratio 1.69x (BENCHMARKS.md "MCAP writer (public vs FastWriter)", bench/bench_mcap_writer.py).
"""

from __future__ import annotations

import struct
from typing import IO, Any

from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

# opcode, record length, channel id, sequence, log time, publish time (MCAP Message record)
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 2 + 4 + 8 + 8  # the record's bytes before its data


def missing_private(writer: Writer) -> list[str]:
    """The private state of mcap's Writer that `FastWriter.add_message` uses and `writer`
    lacks (empty with the mcap versions pyproject.toml allows; tests/unit/test_mcap_fast.py
    fails, naming them, when a release moves them)."""
    missing = [n for n in ("_Writer__statistics", "_Writer__chunk_size",
                           "_Writer__finalize_chunk", "_Writer__chunk_builder")
               if not hasattr(writer, n)]
    st = getattr(writer, "_Writer__statistics", None)
    missing += [f"statistics.{n}" for n in ("message_count", "message_start_time",
                                            "message_end_time", "channel_message_counts")
                if st is not None and not hasattr(st, n)]
    cb = getattr(writer, "_Writer__chunk_builder", None)
    missing += [f"chunk_builder.{n}" for n in ("record_writer", "message_indices",
                                               "num_messages", "message_start_time",
                                               "message_end_time")
                if cb is not None and not hasattr(cb, n)]
    if cb is not None and not hasattr(getattr(cb, "record_writer", None), "_buffer"):
        missing.append("chunk_builder.record_writer._buffer")
    return missing


class FastWriter(Writer):
    """An mcap Writer (chunked) whose `add_message` skips the record objects."""

    def __init__(self, output: IO[Any], **kwargs: Any) -> None:
        super().__init__(output, **kwargs)
        # an unchunked Writer has no chunk builder (None): mcap's own add_message then
        self.fast = (getattr(self, "_Writer__chunk_builder", None) is not None
                     and not missing_private(self))

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """As `mcap.writer.Writer.add_message`: log_time/publish_time [ns], data bytes."""
        if not self.fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        st = self._Writer__statistics  # type: ignore[attr-defined]
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        buf = cb.record_writer._buffer
        offset = buf.tell()
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id,
                                                                  records=[])
        index.records.append((log_time, offset))
        cb.num_messages += 1
        buf.write(_MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id,
                                sequence, log_time, publish_time))
        buf.write(data)
        if buf.tell() > self._Writer__chunk_size:  # type: ignore[attr-defined]
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]

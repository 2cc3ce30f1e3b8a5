"""recorder.mcap_fast.FastWriter writes the very bytes mcap's own Writer writes, through
mcap's private state; these tests fail when an mcap release moves that state (pyproject.toml
bounds mcap to the minor versions they passed on)."""

from __future__ import annotations

import io
import random

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from recorder.mcap_fast import FastWriter, missing_private


def _write(cls: type[Writer], messages: list[tuple[int, int, bytes, int, int]]) -> bytes:
    out = io.BytesIO()
    w = cls(out, chunk_size=4096, compression=CompressionType.ZSTD)
    w.start(profile="", library="test")
    sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    for topic in ("a", "b", "c"):
        w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
    for ch, log_ns, data, pub_ns, seq in messages:
        w.add_message(channel_id=ch, log_time=log_ns, data=data, publish_time=pub_ns,
                      sequence=seq)
    w.finish()
    return out.getvalue()


def test_the_private_state_fast_writer_uses_is_there() -> None:
    import mcap

    version = getattr(mcap, "__version__", "?")
    w = FastWriter(io.BytesIO(), chunk_size=4096)
    assert missing_private(w) == [], f"mcap {version} moved what FastWriter uses"
    assert w.fast
    # an unchunked writer has no chunk to write into: mcap's own add_message
    assert not FastWriter(io.BytesIO(), use_chunking=False).fast


def test_missing_private_names_what_is_gone() -> None:
    w = FastWriter(io.BytesIO(), chunk_size=4096)
    del w._Writer__chunk_size  # type: ignore[attr-defined]
    w._Writer__statistics = object()  # type: ignore[attr-defined]
    gone = missing_private(w)
    assert "_Writer__chunk_size" in gone and "statistics.message_count" in gone


def test_unchunked_fast_writer_falls_back_to_mcaps_bytes() -> None:
    msgs = [(1, 1_000 + i, bytes([i % 256]) * i, i, i) for i in range(50)]

    def unchunked(cls: type[Writer]) -> bytes:
        out = io.BytesIO()
        w = cls(out, use_chunking=False)
        w.start(profile="", library="test")
        sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        w.register_channel(topic="a", message_encoding="json", schema_id=sid)
        for ch, log_ns, data, pub_ns, seq in msgs:
            w.add_message(channel_id=ch, log_time=log_ns, data=data, publish_time=pub_ns,
                          sequence=seq)
        w.finish()
        return out.getvalue()

    assert unchunked(FastWriter) == unchunked(Writer)


def test_fast_writer_output_is_byte_for_byte_mcaps() -> None:
    rng = random.Random(7)
    msgs = []
    for i in range(3000):
        # log times mostly rising, sometimes earlier (merged logs), payloads of any size
        t = 1_000_000_000 + i * 1000 + rng.choice((0, 0, 0, -5000))
        msgs.append((rng.randrange(1, 4), t, rng.randbytes(rng.randrange(0, 600)),
                     i * 50_000_000, i))
    fast = FastWriter(io.BytesIO(), chunk_size=4096)
    assert fast.fast  # the private state it relies on is there (else it falls back)
    a, b = _write(Writer, msgs), _write(FastWriter, msgs)
    assert a == b
    reader = make_reader(io.BytesIO(b))
    got = [(c.id, m.log_time, m.data, m.publish_time, m.sequence)
           for _s, c, m in reader.iter_messages(log_time_order=False)]
    assert got == msgs
    summary = reader.get_summary()
    stats = summary.statistics if summary is not None else None
    assert stats is not None
    assert stats.message_count == len(msgs)
    assert stats.message_start_time == min(m[1] for m in msgs)
    assert stats.message_end_time == max(m[1] for m in msgs)

"""The layout of a formation-fleet recording shared by its writer (recorder.mcap_write)
and its reader (recorder.mcap_io): which model travels on each category's keys, schema
names, the categories of the recorder's own channels, the file's magic, the publish-time
clock, and where a recording lives while it is written (``run.mcap.part``, renamed to
``run.mcap`` once it is finalised)."""

from __future__ import annotations

import math
from pathlib import Path

from fleet.wire.keys import Category
from fleet.wire.messages import (
    AllPairsState,
    Command,
    Consensus,
    Control,
    Dissemination,
    Ellipse,
    Message,
    Pose,
    ProcessMetrics,
    State,
    Telemetry,
    Truth,
)

# Which pydantic model travels on the keys of each category.
MODEL_OF: dict[Category, type[Message]] = {
    Category.POSE: Pose,
    Category.STATE: State,
    Category.CONSENSUS: Consensus,
    Category.COMMAND: Command,
    Category.TELEMETRY: Telemetry,
    Category.TRUTH: Truth,
    Category.ELLIPSE: Ellipse,
    Category.DISSEMINATION: Dissemination,
    Category.CONTROL: Control,
    Category.SHUTDOWN: Control,
    Category.METRICS: ProcessMetrics,
    Category.ALL_PAIRS: AllPairsState,
}
SCHEMA_PREFIX = "fleet."
MODEL_BY_SCHEMA: dict[str, type[Message]] = {
    SCHEMA_PREFIX + m.__name__: m for m in MODEL_OF.values()
}
# Category name used for keys outside the known layout (still recorded, without schema).
UNKNOWN_CATEGORY = "unknown"
# Category name of derived (visual) channels written by the recorder itself.
DERIVED_CATEGORY = "derived"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def sim_ns(stamp_s: float) -> int:
    """Simulated stamp [s] -> MCAP publish_time [ns] (clamped to >= 0: MCAP times are
    unsigned; non-finite stamps map to 0)."""
    if not math.isfinite(stamp_s) or stamp_s <= 0.0:
        return 0
    return round(stamp_s * 1e9)

# A recording being written (or one whose writer never finalised it) carries this suffix.
PART_SUFFIX = ".part"


def part_path(path: str | Path) -> Path:
    """Where the recording that ends up at `path` is written until it is finalised."""
    p = Path(path)
    return p.with_name(p.name + PART_SUFFIX)

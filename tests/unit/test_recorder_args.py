"""`orchestrator.py run --recorder-arg`: checked before anything is launched."""

from __future__ import annotations

import pytest

from fleet.errors import ConfigError
from recorder.cli import check_recorder_args


def test_accepts_the_recorders_own_options() -> None:
    check_recorder_args(("--intake=discard", "--scene-hz", "5", "--sched", "nice"))
    check_recorder_args(())


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (("--intake=bogus",), ("--intake", "bogus", "discard")),
        (("--scene-hz", "fast"),  ("--scene-hz", "fast")),
        (("--no-such-option",), ("--no-such-option",)),
        (("--scene-hz=-1",), ("--scene-hz", "-1", ">= 0")),
        (("--poll", "-0.5"), ("--poll", "-0.5", ">= 0")),
        (("--out=/tmp/elsewhere",), ("--out", "orchestrator")),
        (("--connect", "tcp/127.0.0.1:7447"), ("--connect", "orchestrator")),
        (("--ou=/tmp/elsewhere",), ("--out", "orchestrator")),  # argparse abbreviation
        (("--mode", "lockstep"), ("--mode", "orchestrator")),  # even the default value
        (("--out", "<out>"), ("--out", "orchestrator")),
    ],
)
def test_rejects_with_a_message_naming_the_argument(
    args: tuple[str, ...], names: tuple[str, ...]
) -> None:
    with pytest.raises(ConfigError) as exc:
        check_recorder_args(args)
    for name in names:
        assert name in str(exc.value)

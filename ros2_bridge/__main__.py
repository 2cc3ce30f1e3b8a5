"""`python -m ros2_bridge --run RUN --scenario-json FILE --connect ENDPOINT --mode realtime`."""

import sys

from ros2_bridge.process import cli

sys.exit(cli())

"""`python -m camera_sim --run RUN --scenario-json FILE --connect ENDPOINT`."""

import sys

from camera_sim.process import cli

sys.exit(cli())

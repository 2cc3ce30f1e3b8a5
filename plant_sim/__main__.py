"""`python -m plant_sim --run RUN --scenario-json FILE --connect ENDPOINT [--mode ...]`."""

import sys

from plant_sim.process import cli

sys.exit(cli())

"""`python -m recorder --run RUN --scenario-json FILE --connect ENDPOINT --out DIR`."""

import sys

from recorder.cli import cli

sys.exit(cli())

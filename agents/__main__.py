import sys

from agents.process import cli

sys.exit(cli())

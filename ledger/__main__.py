import sys

from .peer import cli

sys.exit(cli())

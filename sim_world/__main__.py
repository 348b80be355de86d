import sys

from .process import cli

sys.exit(cli())

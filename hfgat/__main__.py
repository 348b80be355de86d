import signal
import sys

from .proc import exit_interrupted

# Ctrl-C while the command's modules load (torch, zenoh) ends it at once with 130;
# hfgat.cli.main installs the handler each command runs under
signal.signal(signal.SIGINT, exit_interrupted)
from .cli import main  # noqa: E402

sys.exit(main())

import os
import signal
import sys


def _interrupted_while_loading(signum, frame):  # noqa: ARG001
    # Ctrl-C while the command's modules load (torch, zenoh): nothing has started yet, so
    # end at once with the exit of a later Ctrl-C, without running a half-loaded
    # interpreter's exit handlers
    os.write(2, b"hfgat: interrupted\n")
    os._exit(130)


signal.signal(signal.SIGINT, _interrupted_while_loading)
from .cli import main  # noqa: E402

signal.signal(signal.SIGINT, signal.default_int_handler)
sys.exit(main())

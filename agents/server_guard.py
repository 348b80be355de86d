"""The first module the UAV process server preloads (``agents.server.PRELOAD``): it gives
the server a parent-death signal, so that it ends with the launcher even when the
launcher is killed with SIGKILL. Without it the server ends only at EOF on its "alive"
pipe, which any process that still holds a write end of that pipe would delay forever
(the UAVs close theirs, ``agents.server._release_forkserver``). It acts only where the
launcher set PARENT_ENV (``agents.server.start``), and the server holds nothing to
clean up, so the signal is SIGKILL."""

from __future__ import annotations

import os
import signal

from hfgat.proc import PARENT_ENV, die_with_parent

if os.environ.get(PARENT_ENV, "").isdigit() and int(os.environ[PARENT_ENV]) != os.getpid():
    die_with_parent(signal.SIGKILL)

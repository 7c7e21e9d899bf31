"""Worker processes that end with the process that started them.

A Monte Carlo pool worker or a tuning worker killed with its parent (``kill -9``, the OOM killer)
must not run on as an orphan, writing trials or burning a core for nobody. :func:`die_with_parent`
asks Linux to send SIGKILL when the parent goes (``prctl(PR_SET_PDEATHSIG)``), and on every system
also starts a thread that polls ``os.getppid()``.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

#: Seconds between two looks at the parent's pid (the fallback where prctl is missing).
POLL_S = 0.25

_PR_SET_PDEATHSIG = 1


def _pdeathsig() -> bool:
    """Ask the kernel for SIGKILL when the parent thread ends (Linux only)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def die_with_parent(parent: int) -> None:
    """End this process (exit status 1, at once) when the process ``parent`` ends.

    Parameters
    ----------
    parent : int
        Pid of the process that started this one (``os.getpid()`` there, passed as an argument:
        by the time this runs the parent may already be gone, and ``os.getppid()`` would then
        name whoever adopted the orphan).
    """
    _pdeathsig()
    if os.getppid() != parent:  # gone before prctl took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="smcarm-parent-watch", daemon=True).start()

"""Worker processes that end with the process that started them."""

from __future__ import annotations

import os
import threading
import time

#: How often a worker checks that its parent is alive (s).
POLL_S = 1.0


def die_with_parent(parent_pid: int, poll_s: float = POLL_S) -> threading.Thread:
    """In a pool worker: exit at once when `parent_pid` is no longer this process's parent
    (the parent died, even by SIGKILL, and the worker was re-parented). A daemon thread polls
    `os.getppid()`; returns it. Call from the pool's initializer with the driver's pid."""

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    t = threading.Thread(target=watch, name="die-with-parent", daemon=True)
    t.start()
    return t

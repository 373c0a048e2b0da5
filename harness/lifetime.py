"""Child processes that end with their parent, so that nothing runs on unowned after a kill."""

from __future__ import annotations

import os
import select
import threading
import time


def exit_with_parent(parent: int, poll_s: float = 1.0) -> None:
    """End this process once the process `parent` is gone (SIGTERM, SIGKILL): a watcher thread
    waits on a pidfd of it and exits at once. `parent` need not be this process's own parent (pool
    workers are the fork server's children, and watch the process that started the pool); where
    pidfds are missing (not Linux >= 5.3), it polls it every `poll_s`. For pool workers and Hogwild
    workers alike."""

    def watch() -> None:
        try:
            fd = os.pidfd_open(parent)
        except ProcessLookupError:  # already gone
            os._exit(1)
        except (AttributeError, OSError):
            while _exists(parent):
                time.sleep(poll_s)
            os._exit(1)
        select.select([fd], [], [])
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # there, and someone else's
        return True
    return True

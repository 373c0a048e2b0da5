"""Child processes that end with their parent, so that nothing runs on unowned after a kill."""

from __future__ import annotations

import os
import threading
import time


def exit_with_parent(parent: int, poll_s: float = 1.0) -> None:
    """End this process once `parent` is gone (SIGTERM, SIGKILL): a watcher thread sees the
    process re-parented and exits at once. For pool workers and Hogwild workers alike."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()

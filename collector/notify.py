"""Optional webhook notifications, so an operator asleep at home learns that the robot waits.

Posting happens on a background thread: the collector loop never waits on the network.
"""

from __future__ import annotations

import json
import queue
import threading
import urllib.request
from collections.abc import Callable
from typing import Any

NOTIFY_TIMEOUT_S = 10.0


class WebhookNotifier:
    def __init__(self, url: str, on_error: Callable[[str], None] | None = None) -> None:
        self.url = url
        self._on_error = on_error
        self._queue: queue.Queue[dict[str, Any] | None] = queue.Queue(maxsize=100)
        self._thread = threading.Thread(target=self._run, name="webhook", daemon=True)
        self._thread.start()

    def notify(self, payload: dict[str, Any]) -> None:
        try:
            self._queue.put_nowait(payload)
        except queue.Full:  # a dead endpoint must not grow memory without bound
            if self._on_error:
                self._on_error("webhook queue full; dropping a notification")

    def close(self, timeout: float = 2.0) -> None:
        self._queue.put(None)
        self._thread.join(timeout)

    def _run(self) -> None:
        while (payload := self._queue.get()) is not None:
            request = urllib.request.Request(
                self.url,
                data=json.dumps(payload).encode(),
                headers={"Content-Type": "application/json"},
                method="POST",
            )
            try:
                with urllib.request.urlopen(request, timeout=NOTIFY_TIMEOUT_S):
                    pass
            except Exception as err:  # report and go on: notifications are best effort
                if self._on_error:
                    self._on_error(f"webhook to {self.url} failed: {err}")

"""Run an app under uvicorn in a background thread of the collector process.

The collector's main thread owns SIGTERM/SIGINT and the loop; the server thread installs no
signal handlers (uvicorn skips them off the main thread) and does not touch logging config.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import uvicorn
from fastapi import FastAPI

from schemas.errors import SsvtpError


class ServerStartError(SsvtpError):
    """The HTTP server could not start (typically: the port is taken)."""


@dataclass
class RunningServer:
    server: uvicorn.Server
    thread: threading.Thread
    app: FastAPI
    host: str
    port: int

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    def stop(self, timeout: float = 10.0) -> None:
        """Ask the server to exit, end open event streams, and wait for the thread."""
        settings = getattr(self.app.state, "stream_settings", None)
        if settings is not None:
            settings.closing.set()
        self.server.should_exit = True
        self.thread.join(timeout)
        if self.thread.is_alive():
            self.server.force_exit = True
            self.thread.join(2.0)


def start_server(
    app: FastAPI,
    host: str = "127.0.0.1",
    port: int = 0,
    *,
    access_log: bool = False,
    startup_timeout_s: float = 15.0,
) -> RunningServer:
    """Start serving ``app``; returns once the socket accepts connections. Port 0 picks one."""
    config = uvicorn.Config(
        app,
        host=host,
        port=port,
        log_config=None,  # leave the process's logging as the collector configured it
        access_log=access_log,
        lifespan="on",
        timeout_graceful_shutdown=3,  # bounds shutdown if a client holds a connection open
    )
    server = uvicorn.Server(config)
    failure: list[BaseException] = []

    def run() -> None:
        try:
            server.run()
        except BaseException as err:  # uvicorn reports a failed bind as SystemExit
            failure.append(err)

    thread = threading.Thread(target=run, name=f"http-{host}:{port}", daemon=True)
    thread.start()
    deadline = time.monotonic() + startup_timeout_s
    while not server.started:
        if not thread.is_alive():
            why = f" ({failure[0]!r})" if failure else ""
            raise ServerStartError(
                f"the HTTP server could not start on {host}:{port}{why}; is the port in use?"
            )
        if time.monotonic() > deadline:
            server.should_exit = True
            raise ServerStartError(f"the HTTP server on {host}:{port} did not start in time")
        time.sleep(0.01)
    bound = server.servers[0].sockets[0].getsockname()[1]
    return RunningServer(server=server, thread=thread, app=app, host=host, port=int(bound))

"""The background server: real socket, port 0, clean stop, no signal handlers, clear errors."""

from __future__ import annotations

import signal
import socket

import httpx
import pytest

from api.app import create_app
from api.server import ServerStartError, start_server
from collector.board import StatusBoard
from tests.api.conftest import TOKEN


def test_port_zero_binds_a_free_port_and_stop_frees_it(board: StatusBoard) -> None:
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    running = start_server(create_app(token=TOKEN, board=board), "127.0.0.1", 0)
    try:
        assert running.port > 0
        assert running.url == f"http://127.0.0.1:{running.port}"
        # start returned, so the socket accepts at once
        assert httpx.get(running.url + "/api/v1/health").status_code == 200
        # the collector's main thread keeps its own signal handlers
        assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    finally:
        running.stop()
    assert not running.thread.is_alive()
    with pytest.raises(httpx.ConnectError):
        httpx.get(running.url + "/api/v1/health")


def test_port_in_use_is_a_clear_error(board: StatusBoard) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(ServerStartError, match="port in use"):
            start_server(create_app(token=TOKEN, board=board), "127.0.0.1", port)


def test_empty_token_is_refused() -> None:
    with pytest.raises(ValueError, match="token"):
        create_app(token="")

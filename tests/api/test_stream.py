"""Server-sent events: order, status events, Last-Event-ID, keep-alive, disconnect."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import numpy as np

from api.server import RunningServer
from collector.board import StatusBoard
from tests.api.conftest import ServerFactory

STREAM = "/api/v1/collector/events/stream"


@dataclass
class Sse:
    event: str | None
    id: str | None
    data: str | None
    comment: str | None = None


def parse(lines: Iterator[str]) -> Iterator[Sse]:
    """A minimal SSE parser, strict enough to catch framing mistakes."""
    event = id_ = comment = None
    data: list[str] = []
    for line in lines:
        if line == "":
            if data or comment is not None:
                yield Sse(event, id_, "\n".join(data) if data else None, comment)
            event = id_ = comment = None
            data = []
        elif line.startswith(":"):
            comment = line[1:].strip()
        else:
            name, _, value = line.partition(":")
            value = value.removeprefix(" ")
            if name == "event":
                event = value
            elif name == "id":
                id_ = value
            elif name == "data":
                data.append(value)
            elif name != "retry":
                raise AssertionError(f"unexpected SSE field {name!r}")


def collect(
    client: httpx.Client, n: int, headers: dict[str, str] | None = None, **params: int
) -> list[Sse]:
    got: list[Sse] = []
    with client.stream("GET", STREAM, headers=headers or {}, params=params) as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        for item in parse(response.iter_lines()):
            got.append(item)
            if len(got) >= n:
                break
    return got


def test_events_in_order_with_a_status_event(client: httpx.Client, board: StatusBoard) -> None:
    for i in range(3):
        board.event("info", f"event {i}")
    got = collect(client, 4)
    named = [g for g in got if g.event != "status"]
    assert [(g.id, g.event) for g in named] == [("1", "info"), ("2", "info"), ("3", "info")]
    assert [json.loads(g.data or "")["message"] for g in named] == ["event 0", "event 1", "event 2"]
    status = [g for g in got if g.event == "status"]
    assert len(status) == 1 and status[0].id is None  # status must not move Last-Event-ID
    assert json.loads(status[0].data or "")["state"] == "starting"


def test_live_events_and_status_changes_arrive(client: httpx.Client, board: StatusBoard) -> None:
    got: list[Sse] = []
    with client.stream("GET", STREAM) as response:
        lines = parse(response.iter_lines())
        first = next(lines)
        assert first.event == "status"  # the current status comes at once
        board.event("sample", "sample 1")
        board.publish(acknowledged=1)
        for item in lines:
            got.append(item)
            if item.event == "status":
                break
    assert got[0].event == "sample" and got[0].id == "1"
    assert json.loads(got[-1].data or "")["acknowledged"] == 1


def test_last_event_id_resumes(client: httpx.Client, board: StatusBoard) -> None:
    for i in range(5):
        board.event("info", f"event {i}")
    got = collect(client, 3, headers={"Last-Event-ID": "3"})
    ids = [g.id for g in got if g.event != "status"]
    assert ids == ["4", "5"]
    # ?after= does the same for clients that cannot set headers; the header wins over it
    assert [g.id for g in collect(client, 2, after=4) if g.event != "status"] == ["5"]
    with_both = collect(client, 3, headers={"Last-Event-ID": "3"}, after=4)
    assert [g.id for g in with_both if g.event != "status"] == ["4", "5"]


def test_last_event_id_beyond_the_log_replays(client: httpx.Client, board: StatusBoard) -> None:
    board.event("info", "after a collector restart")
    got = collect(client, 2, headers={"Last-Event-ID": "999"})
    assert [g.id for g in got if g.event != "status"] == ["1"]


def test_keepalive_comment_when_idle(make_server: ServerFactory, board: StatusBoard) -> None:
    running = make_server(board=board, sse_poll_s=0.02, sse_keepalive_s=0.2)
    with httpx.Client(base_url=running.url, timeout=5.0) as http:
        got = collect(http, 2)
    assert got[0].event == "status"
    assert got[1].comment == "keep-alive"


def test_stream_ends_when_the_client_disconnects(
    server: RunningServer, client: httpx.Client
) -> None:
    settings = server.app.state.stream_settings
    with client.stream("GET", STREAM) as response:
        # keep the iterator referenced: collecting it would close the connection early
        events = parse(response.iter_lines())
        next(events)
        assert settings.open_streams == 1
    deadline = time.monotonic() + 5.0
    while settings.open_streams and time.monotonic() < deadline:
        time.sleep(0.02)
    assert settings.open_streams == 0


def test_server_stops_with_a_stream_open(make_server: ServerFactory, board: StatusBoard) -> None:
    running = make_server(board=board)
    with httpx.Client(base_url=running.url, timeout=5.0) as http, http.stream("GET", STREAM) as r:
        events = parse(r.iter_lines())
        next(events)
        assert running.app.state.stream_settings.open_streams == 1
        running.stop()
    assert not running.thread.is_alive()


def test_numpy_values_in_event_data_do_not_break_the_log(
    client: httpx.Client, board: StatusBoard
) -> None:
    board.event("sample", "force reached", force_n=np.float32(20.5), pose=np.arange(3))
    board.event("info", "next")
    listed = client.get("/api/v1/collector/events").json()
    assert listed[0]["data"] == {"force_n": 20.5, "pose": [0, 1, 2]}
    streamed = [g for g in collect(client, 3) if g.event != "status"]
    assert [g.id for g in streamed] == ["1", "2"]
    assert json.loads(streamed[0].data or "")["data"]["force_n"] == 20.5

"""A real StatusBoard, a test "driver" thread playing the collector's side, and a real uvicorn
server on a 127.0.0.1 socket for each test."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import httpx
import numpy as np
import pytest

from api.app import create_app
from api.server import RunningServer, start_server
from collector.board import Command, Coverage, StatusBoard
from schemas.collector import (
    CollectorState,
    CollectorStatus,
    Prompt,
    PromptKind,
    RoundProgress,
)

TOKEN = "test-operator-token-123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def new_board(target: int = 20) -> StatusBoard:
    now = time.time()
    return StatusBoard(
        CollectorStatus(
            state=CollectorState.STARTING,
            rig="sim",
            clock="sim",
            acknowledged=0,
            target=target,
            skipped=0,
            shards=0,
            started_unix=now,
            updated_unix=now,
        )
    )


class Driver(threading.Thread):
    """Plays the collector loop: publishes samples and prompts, obeys commands from the board.

    On a confirm of the current prompt it clears the prompt and goes back to collecting, the
    way the daemon does; pause/resume/stop change the state. Every command is recorded.
    """

    def __init__(self, board: StatusBoard) -> None:
        super().__init__(name="test-driver", daemon=True)
        self.board = board
        self.commands: list[Command] = []
        self._cv = threading.Condition()
        self._halt = threading.Event()
        self.round_index = 0
        self.points = np.stack(
            np.meshgrid(np.linspace(0.05, 0.45, 5), np.linspace(0.05, 0.45, 4)), axis=-1
        ).reshape(-1, 2)
        self.done: set[int] = set()
        self.skipped: set[int] = set()

    # --- the loop ---------------------------------------------------------------------------

    def run(self) -> None:
        while not self._halt.is_set():
            command = self.board.next_command(timeout=0.02)
            if command is None:
                continue
            self.handle(command)
            with self._cv:
                self.commands.append(command)
                self._cv.notify_all()

    def handle(self, command: Command) -> None:
        board = self.board
        if command.name == "confirm":
            prompt = board.snapshot().prompt
            if prompt is None or prompt.id != command.prompt_id:
                return  # stale confirm: ignored, as the daemon must
            description = command.confirmation.description if command.confirmation else None
            if prompt.kind == PromptKind.RESET_SURFACE:
                self.start_round(description or "")
            board.publish(state=CollectorState.COLLECTING, prompt=None)
            board.event("state", "collecting again", prompt_id=prompt.id)
        elif command.name == "pause":
            board.publish(state=CollectorState.PAUSED)
            board.event("state", "paused by the operator")
        elif command.name == "resume":
            board.publish(state=CollectorState.COLLECTING)
            board.event("state", "resumed by the operator")
        elif command.name == "stop":
            board.publish(state=CollectorState.DONE)
            board.event("state", "stopped by the operator")

    def halt(self) -> None:
        self._halt.set()
        self.join(2.0)

    def wait_for(self, name: str, timeout: float = 5.0) -> Command:
        with self._cv:
            found = self._cv.wait_for(
                lambda: any(c.name == name for c in self.commands), timeout=timeout
            )
            assert found, f"the driver never received a {name!r} command"
            return next(c for c in self.commands if c.name == name)

    # --- what the loop publishes ------------------------------------------------------------

    def start_round(self, description: str = "sim surface") -> None:
        self.round_index += 1
        self.done, self.skipped = set(), set()
        self.board.set_coverage(
            Coverage((0.0, 0.5, 0.0, 0.5), self.points, frozenset(), frozenset())
        )
        self.board.publish(
            state=CollectorState.COLLECTING,
            round=RoundProgress(
                index=self.round_index,
                seed=self.round_index,
                points_total=len(self.points),
                points_done=0,
                points_skipped=0,
                description=description,
            ),
        )
        self.board.event("round", f"round {self.round_index} started", index=self.round_index)

    def publish_sample(self) -> str:
        status = self.board.snapshot()
        n = status.acknowledged + 1
        sample_id = f"r{self.round_index:03d}-s{n:05d}"
        camera = np.full((64, 64), (n * 37) % 256, dtype=np.uint8)
        tactile = np.zeros((80, 60, 3), dtype=np.uint8)
        tactile[..., 0] = 255  # pure red in RGB: the PNG must come out red
        self.board.set_thumbnails(camera, tactile, sample_id)
        index = len(self.done) + len(self.skipped)
        self.done.add(index)
        self.board.set_coverage(
            Coverage(
                (0.0, 0.5, 0.0, 0.5),
                self.points,
                frozenset(self.done),
                frozenset(self.skipped),
                current=index + 1 if index + 1 < len(self.points) else None,
            )
        )
        round_ = status.round
        self.board.publish(
            acknowledged=n,
            latest_sample_id=sample_id,
            rate_per_min=12.5,
            eta_s=(status.target - n) * 4.8,
            round=round_.model_copy(update={"points_done": len(self.done)}) if round_ else None,
        )
        self.board.event("sample", f"sample {sample_id} acknowledged", sample_id=sample_id)
        return sample_id

    def skip_point(self) -> None:
        self.skipped.add(len(self.done) + len(self.skipped))
        self.board.set_coverage(
            Coverage(
                (0.0, 0.5, 0.0, 0.5), self.points, frozenset(self.done), frozenset(self.skipped)
            )
        )
        self.board.event("skip", "point skipped: no contact")

    def raise_reset(self, prompt_id: str = "reset-1") -> Prompt:
        prompt = Prompt(
            id=prompt_id,
            kind=PromptKind.RESET_SURFACE,
            title="Reset the surface",
            message=f"Round {self.round_index} is done. Lay out a new surface.",
            steps=["Clear the table", "Lay out 5-15 new garments or objects", "Describe them"],
            needs_description=True,
            created_unix=time.time(),
        )
        self.board.publish(state=CollectorState.AWAITING_RESET, prompt=prompt)
        self.board.event("prompt", prompt.title, prompt_id=prompt.id)
        return prompt

    def raise_fault(self, prompt_id: str = "fault-1") -> Prompt:
        prompt = Prompt(
            id=prompt_id,
            kind=PromptKind.FAULT,
            title="Tactile sensor not responding",
            message="The DIGIT returned no frame for 5 s.",
            steps=["Check the USB cable of the DIGIT", "Re-plug it", "Confirm below"],
            fault_code="tactile_timeout",
            created_unix=time.time(),
        )
        self.board.publish(state=CollectorState.FAULTED, prompt=prompt)
        self.board.event("fault", prompt.title, prompt_id=prompt.id)
        return prompt


@pytest.fixture
def board() -> StatusBoard:
    return new_board()


@pytest.fixture
def driver(board: StatusBoard) -> Iterator[Driver]:
    drv = Driver(board)
    drv.start()
    yield drv
    drv.halt()


ServerFactory = Callable[..., RunningServer]


@pytest.fixture
def make_server() -> Iterator[ServerFactory]:
    started: list[RunningServer] = []

    def make(**kwargs: object) -> RunningServer:
        kwargs.setdefault("token", TOKEN)
        running = start_server(create_app(**kwargs), "127.0.0.1", 0)  # type: ignore[arg-type]
        started.append(running)
        return running

    yield make
    for running in started:
        running.stop()


@pytest.fixture
def server(make_server: ServerFactory, board: StatusBoard, driver: Driver) -> RunningServer:
    return make_server(board=board, sse_poll_s=0.05)


@pytest.fixture
def client(server: RunningServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=5.0) as http:
        yield http

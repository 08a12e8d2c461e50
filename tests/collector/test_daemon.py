"""The daemon on the sim rig, in-process: rounds, shards, prompts, faults, stop."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from collector.board import Command, StatusBoard
from collector.daemon import CollectorDaemon, DiskUsage, initial_status
from collector.progress import load_index
from hardware.registry import Rig, make_rig
from hardware.sim.world import SimWorld
from schemas.collector import (
    CollectorConfig,
    CollectorState,
    GridConfig,
    PromptConfirmation,
    PromptKind,
)
from schemas.errors import ConfigError
from schemas.rig import RigConfig
from schemas.shard_scan import metadata_json
from schemas.shards import (
    INPROGRESS_SUFFIX,
    METADATA_RIG,
    METADATA_ROUND,
    QUARANTINE_DIR,
    SHARD_DIR,
    TOPIC_CAMERA_IMAGE,
    TOPIC_SAMPLE,
    TOPIC_TACTILE_IMAGE,
    SampleRecord,
)
from schemas.wire import decode_raw_image

REGION = (0.0, 0.13, 0.0, 0.13)  # 16 grid points per round


def sim_world(rig: Rig) -> SimWorld:
    world = rig.capabilities.extras["sim_world"]
    assert isinstance(world, SimWorld)
    return world


def collector_config(tmp_path: Path, **changes: object) -> CollectorConfig:
    base: dict[str, object] = {
        "data_dir": tmp_path / "data",
        "target_pairs": 10,
        "seed": 3,
        "auto_reset": True,
        "samples_per_shard": 10,
        "min_free_bytes": 0,
        "grid": GridConfig(region=REGION),
    }
    base.update(changes)
    return CollectorConfig.model_validate(base)


@dataclass
class Running:
    daemon: CollectorDaemon
    board: StatusBoard
    rig: Rig
    thread: threading.Thread
    result: list[int]

    def wait(self, predicate: Callable[[], bool], timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out; status: {self.board.snapshot()}")
            if not self.thread.is_alive() and not predicate():
                raise AssertionError(f"daemon ended early; status: {self.board.snapshot()}")
            time.sleep(0.01)

    def join(self, timeout: float = 120.0) -> int:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "daemon did not finish"
        return self.result[0]

    def confirm(self, **answer: object) -> None:
        prompt = self.board.snapshot().prompt
        assert prompt is not None
        self.board.submit(Command("confirm", prompt.id, PromptConfirmation.model_validate(answer)))


@pytest.fixture
def start_daemon() -> Iterator[Callable[..., Running]]:
    started: list[Running] = []

    def start(
        config: CollectorConfig,
        rig_config: RigConfig | None = None,
        disk_usage: Callable[[Path], DiskUsage] | None = None,
    ) -> Running:
        rig = make_rig(rig_config or RigConfig())
        board = StatusBoard(status=initial_status(config, rig))
        daemon = CollectorDaemon(config, rig, board, disk_usage=disk_usage)
        result: list[int] = []
        thread = threading.Thread(target=lambda: result.append(daemon.run()), daemon=True)
        thread.start()
        running = Running(daemon, board, rig, thread, result)
        started.append(running)
        return running

    yield start
    for running in started:
        running.daemon.request_stop()
        running.thread.join(30)


def read_samples(shard_dir: Path) -> list[tuple[SampleRecord, np.ndarray, np.ndarray]]:
    out = []
    for path in sorted(shard_dir.glob("*.mcap")):
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            by_seq: dict[int, dict[str, object]] = {}
            for _, channel, message in reader.iter_messages(
                topics=[TOPIC_SAMPLE, TOPIC_CAMERA_IMAGE, TOPIC_TACTILE_IMAGE]
            ):
                by_seq.setdefault(message.sequence, {})[channel.topic] = message.data
        for parts in by_seq.values():
            record = SampleRecord.model_validate_json(parts[TOPIC_SAMPLE])  # type: ignore[arg-type]
            images = []
            for topic in (TOPIC_CAMERA_IMAGE, TOPIC_TACTILE_IMAGE):
                message = RawImage()
                message.ParseFromString(parts[topic])
                images.append(decode_raw_image(message))
            out.append((record, images[0], images[1]))
    return out


def test_collects_rounds_with_auto_reset_into_readable_shards(
    tmp_path: Path, start_daemon: Callable[..., Running]
) -> None:
    config = collector_config(tmp_path, target_pairs=50)
    running = start_daemon(config)
    assert running.join() == 0
    status = running.board.snapshot()
    assert status.state == CollectorState.DONE and status.acknowledged == 50

    shard_dir = config.data_dir / SHARD_DIR
    assert not list(shard_dir.glob(f"*{INPROGRESS_SUFFIX}"))
    samples = read_samples(shard_dir)
    assert len(samples) == 50
    assert len({r.sample_id for r, _, _ in samples}) == 50
    assert {r.round for r, _, _ in samples} == {0, 1, 2, 3}  # 16 points a round
    rig = running.rig.config
    for record, camera, tactile in samples:
        assert camera.shape == (256, 256) and camera.dtype == np.uint8
        assert tactile.shape == (320, 240, 3)
        assert abs(record.contact_force_n - rig.stamp.force_n) <= rig.stamp.force_tolerance_n
        assert record.quality.aligned is True
        assert record.quality.alignment_error_m is not None
        assert record.quality.alignment_error_m <= config.alignment_tolerance_m
        # camera and stamp both centred on the jittered grid point (by the calibrated mount)
        planned_x = record.planned.x + record.jitter_xy_m[0]
        assert record.tactile_pose.x == pytest.approx(planned_x, abs=1e-6)
        assert record.camera_pose.distance_xy(record.tactile_pose) < 1e-6
        assert record.camera_pose.yaw == pytest.approx(record.jitter_yaw_rad)
        assert record.tactile_timestamp_ns > record.camera_timestamp_ns

    # rig and round metadata records, one round description per round
    with sorted(shard_dir.glob("*.mcap"))[0].open("rb") as f:
        metadata = {m.name: metadata_json(m) for m in make_reader(f).iter_metadata()}
    assert metadata[METADATA_RIG]["clock"] == "sim"
    assert metadata[METADATA_ROUND]["grid_points"] == 16

    # forces match the sim's contact model at the recorded poses (the sim is deterministic)
    world = sim_world(running.rig)
    record = next(r for r, _, _ in samples if r.round == 2)
    world.new_round(load_index(shard_dir).rounds[2].meta.seed)
    assert world.contact_force(record.tactile_pose) == pytest.approx(
        record.contact_force_n, abs=1.0
    )


def test_operator_reset_prompts_and_descriptions(
    tmp_path: Path, start_daemon: Callable[..., Running]
) -> None:
    config = collector_config(tmp_path, target_pairs=20, auto_reset=False)
    running = start_daemon(config)
    running.wait(lambda: running.board.snapshot().state == CollectorState.AWAITING_RESET)
    prompt = running.board.snapshot().prompt
    assert prompt is not None and prompt.kind == PromptKind.RESET_SURFACE
    assert prompt.needs_description
    # a confirmation without a description is not enough
    running.board.submit(Command("confirm", prompt.id, PromptConfirmation()))
    time.sleep(0.5)
    assert running.board.snapshot().state == CollectorState.AWAITING_RESET
    running.confirm(description="two towels and a denim shirt", objects=3)
    running.wait(lambda: running.board.snapshot().acknowledged >= 1)
    running.wait(lambda: running.board.snapshot().state == CollectorState.AWAITING_RESET)
    assert running.board.snapshot().acknowledged == 16
    running.confirm(description="a dress with ruffles")
    assert running.join() == 0
    index = load_index(config.data_dir / SHARD_DIR)
    assert index.rounds[0].meta.surface == "two towels and a denim shirt"
    assert index.rounds[1].meta.surface == "a dress with ruffles"


@pytest.mark.parametrize(
    ("fault", "code"),
    [
        ("protective_stop", "protective_stop"),
        ("camera_timeout", "sensor_timeout"),
        ("tactile_disconnect", "device_disconnected"),
    ],
)
def test_injected_fault_prompts_stores_nothing_and_resumes(
    tmp_path: Path, start_daemon: Callable[..., Running], fault: str, code: str
) -> None:
    config = collector_config(tmp_path, target_pairs=8)
    running = start_daemon(config)
    running.wait(lambda: running.board.snapshot().acknowledged >= 2)
    world = sim_world(running.rig)
    world.inject_fault(fault)
    running.wait(lambda: running.board.snapshot().state == CollectorState.FAULTED)
    status = running.board.snapshot()
    assert status.prompt is not None and status.prompt.kind == PromptKind.FAULT
    assert status.prompt.fault_code == code and status.prompt.steps
    stuck_at = status.acknowledged
    time.sleep(0.3)
    assert running.board.snapshot().acknowledged == stuck_at  # nothing stored while faulted
    running.confirm()
    assert running.join() == 0
    samples = read_samples(config.data_dir / SHARD_DIR)
    ids = [r.sample_id for r, _, _ in samples]
    assert len(ids) == 8 == len(set(ids))
    assert all(r.quality.force_ok for r, _, _ in samples)


def test_disk_guard_faults_before_the_disk_fills(
    tmp_path: Path, start_daemon: Callable[..., Running]
) -> None:
    free = {"bytes": 10**12}
    config = collector_config(tmp_path, target_pairs=6, min_free_bytes=10**9)
    running = start_daemon(config, disk_usage=lambda _: DiskUsage(10**13, 0, free["bytes"]))
    running.wait(lambda: running.board.snapshot().acknowledged >= 2)
    free["bytes"] = 10**8
    running.wait(lambda: running.board.snapshot().state == CollectorState.FAULTED)
    prompt = running.board.snapshot().prompt
    assert prompt is not None and prompt.fault_code == "disk_low"
    stuck_at = running.board.snapshot().acknowledged
    running.confirm()  # still full: the fault comes back
    time.sleep(0.5)
    assert running.board.snapshot().state == CollectorState.FAULTED
    assert running.board.snapshot().acknowledged == stuck_at
    free["bytes"] = 10**12
    running.confirm()
    assert running.join() == 0
    assert running.board.snapshot().acknowledged == 6


def test_rejected_pairs_are_retried_once_then_skipped_never_stored(
    tmp_path: Path, start_daemon: Callable[..., Running]
) -> None:
    # a tolerance no real mount meets: every pair fails its alignment check
    config = collector_config(
        tmp_path, target_pairs=5, alignment_tolerance_m=1e-7, max_consecutive_skips=1000
    )
    running = start_daemon(config)
    running.wait(
        lambda: (
            (running.board.snapshot().round or None) is not None
            and running.board.snapshot().skipped >= 16
        ),
        timeout=90,
    )
    running.daemon.request_stop()
    assert running.join() == 0
    events = running.board.events_since(0, limit=10_000)
    assert sum(e.kind == "skip" for e in events) >= 16
    assert sum("retrying" in e.message for e in events) >= 16
    index = load_index(config.data_dir / SHARD_DIR)
    assert index.acknowledged == 0 and len(index.rounds[0].skipped) == 16


def test_pause_resume_and_stop_finish_the_shard(
    tmp_path: Path, start_daemon: Callable[..., Running]
) -> None:
    config = collector_config(tmp_path, target_pairs=1000)
    running = start_daemon(config)
    running.wait(lambda: running.board.snapshot().acknowledged >= 2)
    running.board.submit(Command("pause"))
    running.wait(lambda: running.board.snapshot().state == CollectorState.PAUSED)
    paused_at = running.board.snapshot().acknowledged
    time.sleep(0.4)
    assert running.board.snapshot().acknowledged == paused_at
    running.board.submit(Command("resume"))
    running.wait(lambda: running.board.snapshot().acknowledged > paused_at)
    running.board.submit(Command("stop"))
    assert running.join() == 0
    shard_dir = config.data_dir / SHARD_DIR
    assert not list(shard_dir.glob(f"*{INPROGRESS_SUFFIX}"))
    assert load_index(shard_dir).acknowledged == running.board.snapshot().acknowledged


def test_resume_continues_the_round_from_the_shards(
    tmp_path: Path, start_daemon: Callable[..., Running]
) -> None:
    config = collector_config(tmp_path, target_pairs=1000)
    first = start_daemon(config)
    first.wait(lambda: first.board.snapshot().acknowledged >= 5)
    first.daemon.request_stop()
    first.join()
    done_first = load_index(config.data_dir / SHARD_DIR).rounds[0].done
    second = start_daemon(config.model_copy(update={"target_pairs": 20}))
    assert second.join() == 0
    index = load_index(config.data_dir / SHARD_DIR)
    assert index.acknowledged == 20 and not index.duplicates
    assert done_first < index.rounds[0].done


def test_point_after_point_skipped_faults_the_rig(
    tmp_path: Path, start_daemon: Callable[..., Running]
) -> None:
    config = collector_config(
        tmp_path, target_pairs=5, alignment_tolerance_m=1e-7, max_consecutive_skips=3
    )
    running = start_daemon(config)
    running.wait(lambda: running.board.snapshot().state == CollectorState.FAULTED)
    status = running.board.snapshot()
    assert status.prompt is not None and status.prompt.fault_code == "repeated_skips"
    assert status.skipped == 3 and status.acknowledged == 0
    running.confirm()
    running.wait(lambda: running.board.snapshot().skipped >= 6)
    running.daemon.request_stop()
    assert running.join() == 0


def test_changed_grid_mid_round_is_a_clear_config_error(
    tmp_path: Path, start_daemon: Callable[..., Running]
) -> None:
    config = collector_config(tmp_path, target_pairs=1000)
    first = start_daemon(config)
    first.wait(lambda: first.board.snapshot().acknowledged >= 2)
    first.daemon.request_stop()
    first.join()
    changed = config.model_copy(update={"grid": GridConfig(region=REGION, spacing_m=0.03)})
    daemon = CollectorDaemon(changed, make_rig(RigConfig()))
    with pytest.raises(ConfigError, match="grid configuration changed"):
        daemon.run()
    assert load_index(config.data_dir / SHARD_DIR).acknowledged >= 2  # nothing lost


def _damage(shard_dir: Path, kind: str) -> Path:
    """Damage the second shard of round 0 the way ``kind`` says; returns the damaged file."""
    shard = shard_dir / "r0000_p001.mcap"
    data = shard.read_bytes()
    if kind == "unfinished_damaged_start":
        shard.unlink()
        shard = shard.with_name(shard.name + ".inprogress")
        data = bytes(4096) + data[4096:]
    elif kind == "named_like_no_shard":
        shard.rename(shard_dir / "foo.mcap")
        return shard_dir / "foo.mcap"
    else:
        data = {
            "truncated": data[: len(data) // 2],
            "garbage_after": data + b"\x05garbage" * 100,
            "random": np.random.default_rng(0).bytes(len(data)),
            "empty": b"",
        }[kind]
    shard.write_bytes(data)
    return shard


@pytest.mark.parametrize(
    ("kind", "recovered"),
    [
        ("truncated", True),
        ("garbage_after", True),
        ("random", False),
        ("empty", False),
        ("named_like_no_shard", False),
        ("unfinished_damaged_start", True),
    ],
)
def test_a_damaged_shard_is_quarantined_with_a_fault_and_collection_goes_on(
    tmp_path: Path, start_daemon: Callable[..., Running], kind: str, recovered: bool
) -> None:
    config = collector_config(tmp_path, target_pairs=14, samples_per_shard=6)
    assert start_daemon(config).join() == 0  # r0000_p000 (6), r0000_p001 (6), r0000_p002 (2)
    shard_dir = config.data_dir / SHARD_DIR
    original = _damage(shard_dir, kind).read_bytes()
    running = start_daemon(config.model_copy(update={"target_pairs": 20}))
    running.wait(lambda: running.board.snapshot().state == CollectorState.FAULTED)
    prompt = running.board.snapshot().prompt
    assert prompt is not None and prompt.fault_code == "shard_damaged"
    assert "r0000_p001" in prompt.message or "foo.mcap" in prompt.message
    (held,) = (shard_dir / QUARANTINE_DIR).iterdir()
    assert held.read_bytes() == original  # moved aside unchanged, never deleted
    resumed_from = running.board.snapshot().acknowledged
    assert resumed_from == (14 if recovered and kind != "truncated" else 8) or (
        kind == "truncated" and 8 < resumed_from < 14
    )
    running.confirm()
    assert running.join() == 0
    index = load_index(shard_dir)
    assert index.acknowledged == 20 and not index.duplicates and not index.unreadable
    assert not list(shard_dir.glob(f"*{INPROGRESS_SUFFIX}"))

"""The collection daemon: rounds of the jittered grid, operator prompts, faults and a clean stop.

States: collecting -> awaiting_reset (round done: the operator lays out a new surface and
describes it) -> collecting ...; paused on request; faulted on a hardware fault or a nearly full
disk, with a prompt saying what to do; stopping on SIGTERM/SIGINT or a stop request (the sample in
flight finishes, the shard is finished); done when the target is reached.

Progress is never counted apart from the shards: start-up repairs unfinished shards and rebuilds
what is done from what the shards hold.
"""

from __future__ import annotations

import shutil
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import NamedTuple

import numpy as np

from collector.board import Command, Coverage, StatusBoard
from collector.capture import Capture, CaptureRoutine, SampleRejectedError
from collector.faults import DISK_LOW, REPEATED_SKIPS, SHARD_DAMAGED, FaultAdvice, advice_for
from collector.grid import GridPoint, plan_round, round_seed
from collector.notify import WebhookNotifier
from collector.progress import RoundState, ShardIndex, load_index, read_contents
from collector.shards import recover_damaged, repair_unfinished
from collector.upload import ShardUploader
from hardware.base import TactileFrame
from hardware.errors import HardwareError
from hardware.registry import Rig
from schemas.collector import (
    CollectorConfig,
    CollectorState,
    CollectorStatus,
    Prompt,
    PromptConfirmation,
    PromptKind,
    RoundProgress,
)
from schemas.errors import ConfigError
from schemas.shard_writer import ShardWriter, sample_payloads
from schemas.shards import (
    SHARD_DIR,
    SHARD_SUFFIX,
    RigMetadata,
    RoundMetadata,
    SampleRecord,
    SkipRecord,
    shard_name,
)
from schemas.wire import raw_image

COMMAND_POLL_S = 0.2
RATE_WINDOW = 50  # acknowledged samples the rate is measured over


@dataclass(frozen=True)
class SampleTiming:
    """Where one sample's time went, for the benchmarks and the status."""

    store_s: float  # frames in hand -> acknowledged (encode, write, flush, fsync, publish)
    fsync_s: float  # of which fsync
    capture_wall_s: float  # the capture routine in wall time (sim rendering included)
    robot_s: float  # rig-clock time from the end of the previous sample to this one


class DiskUsage(NamedTuple):
    total: int
    used: int
    free: int


DiskUsageFn = Callable[[Path], DiskUsage]


def software_version() -> str:
    try:
        return version("ssvtp")
    except PackageNotFoundError:
        return "0.0.0+unknown"


class _StopRequestedError(Exception):
    """Unwinds the loop when a stop was requested while waiting for the operator."""


class CollectorDaemon:
    def __init__(
        self,
        config: CollectorConfig,
        rig: Rig,
        board: StatusBoard | None = None,
        disk_usage: DiskUsageFn | None = None,
    ) -> None:
        self.config = config
        self.rig = rig
        self.shard_dir = config.data_dir / SHARD_DIR
        self.board = board or StatusBoard(status=initial_status(config, rig))
        self._disk_usage: DiskUsageFn = disk_usage or (
            lambda path: DiskUsage(*shutil.disk_usage(path))
        )
        self._stop = threading.Event()
        self._routine = CaptureRoutine(rig, config)
        self._writer: ShardWriter | None = None
        self._background: TactileFrame | None = None
        self._ack_times: deque[float] = deque(maxlen=RATE_WINDOW)
        self._index = ShardIndex()
        self._round: RoundState | None = None
        self._plan: list[GridPoint] = []
        self.timings: deque[SampleTiming] = deque(maxlen=100_000)
        self._last_sample_clock_ns: int | None = None
        self._consecutive_skips = 0
        self._notifier = (
            WebhookNotifier(config.http.webhook_url, self._log_info)
            if config.http.webhook_url
            else None
        )
        self._uploader = (
            ShardUploader(config.upload, config.data_dir, self.shard_dir, self.board)
            if config.upload is not None
            else None
        )

    def _log_info(self, message: str) -> None:
        self.board.event("info", message)

    # --- control from other threads -----------------------------------------------------------

    def request_stop(self) -> None:
        """Ask the loop to finish the sample in flight and the shard, then return (signal-safe)."""
        self._stop.set()

    # --- the loop -----------------------------------------------------------------------------

    def run(self) -> int:
        try:
            self._check_shards()
            self._connect()
            while not self._stop.is_set():
                if self._index.acknowledged >= self.config.target_pairs:
                    self._set_state(CollectorState.DONE)
                    self.board.event("state", f"target of {self.config.target_pairs} reached")
                    break
                self._collect_round(self._next_round())
        except _StopRequestedError:
            pass
        finally:
            self._finish_shard()
            if self.board.snapshot().state != CollectorState.DONE:
                self._set_state(CollectorState.STOPPING)
            if self._notifier is not None:
                self._notifier.close()
            if self._uploader is not None:
                assert self.config.upload is not None
                self._uploader.stop(self.config.upload.drain_on_stop_s)
            try:
                self.rig.disconnect()
            except HardwareError as err:
                self.board.event("info", f"disconnect failed: {err}")
        self.board.event("state", "collector stopped")
        return 0

    def _check_shards(self) -> None:
        """Repair what a crash left, quarantine what is damaged, and resume from the rest."""
        self.shard_dir.mkdir(parents=True, exist_ok=True)
        repairs = repair_unfinished(self.shard_dir, self._rebuilt_metadata)
        self._index = load_index(self.shard_dir)
        if self._index.unreadable:
            for path, why in self._index.unreadable:
                repairs.append(recover_damaged(path, why, self._rebuilt_metadata))
            self._index = load_index(self.shard_dir)
        for repair in repairs:
            self.board.event("info", repair.describe())
        self.board.event(
            "info",
            f"resumed from {self._index.shards} shards: {self._index.acknowledged} samples",
        )
        self._publish_progress()
        if self._uploader is not None:
            self._uploader.start()  # the finished shards not yet in the store go first
        damaged = [repair for repair in repairs if repair.damage]
        if damaged:
            self._fault(
                SHARD_DAMAGED, RuntimeError("; ".join(repair.describe() for repair in damaged))
            )

    def _rebuilt_metadata(
        self, path: Path, round_index: int, samples: Sequence[SampleRecord]
    ) -> tuple[RigMetadata, RoundMetadata]:
        """Rig and round records for a damaged shard that lost its own: the round's from a
        sibling shard of the same round, else rebuilt from the configuration and the samples."""
        prefix = shard_name(round_index, 0).split("_p", 1)[0]
        for sibling in sorted(self.shard_dir.glob(f"{prefix}_p*{SHARD_SUFFIX}")):
            try:
                found = read_contents(sibling)
            except Exception:  # a damaged sibling: it is looked at in its turn
                continue
            if found is not None:
                return self._rig_metadata(), found[0]
        seed = round_seed(self.config.seed, round_index)
        return self._rig_metadata(), RoundMetadata(
            round=round_index,
            seed=seed,
            surface=samples[0].surface if samples else "",
            grid_points=len(plan_round(self.config.grid, seed)),
            started_unix=path.stat().st_mtime,
            region=self.config.grid.region,
            note="rebuilt after damage: seed, grid and region from the configuration, surface "
            "from the samples, start time from the damaged file's modification time",
        )

    def _connect(self) -> None:
        while True:
            try:
                self.rig.connect()
                return
            except HardwareError as err:
                self._fault(advice_for(err), err)

    def _next_round(self) -> RoundState:
        """The round to work on: the unfinished last one, or a new one after a surface reset."""
        last = self._index.last_round
        if last is not None and not last.complete:
            resetter = self.rig.capabilities.resetter
            if resetter is not None:  # the sim lays the same surface out again
                resetter.lay_out_new_surface(last.meta.seed)
            self.board.event("round", f"resuming round {last.meta.round}")
            return last
        index = 0 if last is None else last.meta.round + 1
        seed = round_seed(self.config.seed, index)
        description = self._reset_surface(index, seed)
        plan = plan_round(self.config.grid, seed)
        meta = RoundMetadata(
            round=index,
            seed=seed,
            surface=description,
            grid_points=len(plan),
            started_unix=time.time(),
            region=self.config.grid.region,
        )
        state = RoundState(meta=meta)
        self._index.rounds[index] = state
        self.board.event("round", f"round {index} started: {description}", round=index)
        return state

    def _reset_surface(self, round_index: int, seed: int) -> str:
        resetter = self.rig.capabilities.resetter
        if self.config.auto_reset:
            if resetter is not None:
                return resetter.lay_out_new_surface(seed)
            self.board.event(
                "info", "this rig cannot reset its surface itself: asking the operator"
            )
        first = round_index == 0
        prompt = self._prompt(
            PromptKind.RESET_SURFACE,
            "Lay out a new surface" if first else f"Round {round_index - 1} is complete",
            "Lay out 5-15 new garments or objects on the surface in stable poses, then describe "
            "them and confirm.",
            (
                "Clear the surface (keep the base cloth).",
                "Lay out 5-15 different garments or objects: seams, buttons, zippers, edges.",
                "Keep everything flat and under 1 cm high, inside the marked area.",
                "Describe the surface below and confirm.",
            ),
            needs_description=True,
        )
        answer = self._wait_for(prompt, CollectorState.AWAITING_RESET)
        if resetter is not None:  # the sim follows the operator: a new random layout
            resetter.lay_out_new_surface(seed)
        return (answer.description or "").strip()

    def _collect_round(self, round_state: RoundState) -> None:
        self._round = round_state
        self._plan = plan_round(self.config.grid, round_state.meta.seed)
        if len(self._plan) != round_state.meta.grid_points:
            raise ConfigError(
                "the grid configuration changed since this round started; restore it to finish "
                "the round "
                f"({len(self._plan)} points now, {round_state.meta.grid_points} recorded)"
            )
        self._set_state(CollectorState.COLLECTING)
        for point in self._plan:
            if point.index in round_state.visited:
                continue
            self._between_steps()
            if self._stop.is_set() or self._index.acknowledged >= self.config.target_pairs:
                return
            self._check_disk()
            writer = self._shard_for(round_state)  # before the stamp: the background is no-contact
            self._update_coverage(current=point.index)
            started = time.perf_counter()
            capture = self._capture_with_retry(point)
            if capture is not None:
                captured = time.perf_counter()
                self._store(writer, round_state, capture)
                self._record_timing(writer, started, captured)
        self._finish_shard()
        self._update_coverage(current=None)
        self.board.event("round", f"round {round_state.meta.round} complete")

    def _capture_with_retry(self, point: GridPoint) -> Capture | None:
        """A validated capture, or None after the point was skipped (and the skip stored)."""
        attempt = 1
        while True:
            try:
                return self._routine.capture(point, attempt)
            except SampleRejectedError as err:
                if attempt >= 2:
                    self._skip(point, str(err))
                    return None
                self.board.event("info", f"point {point.index} rejected, retrying: {err}")
                attempt += 1
            except HardwareError as err:
                self._fault(advice_for(err), err)
                self._recover()

    # --- storing ------------------------------------------------------------------------------

    def _shard_for(self, round_state: RoundState) -> ShardWriter:
        writer = self._writer
        if writer is not None and writer.samples >= self.config.samples_per_shard:
            self._finish_shard()
            writer = None
        if writer is None:
            part = max(round_state.parts, default=-1) + 1
            writer = ShardWriter(
                self.shard_dir / f"{shard_name(round_state.meta.round, part)}{SHARD_SUFFIX}"
            )
            writer.start(self._rig_metadata(), round_state.meta)
            if self._background is None:
                self._background = self._with_fault_recovery(self._routine.background)
            writer.write_background(
                raw_image(
                    self._background.image, self._background.timestamp_ns, "tactile"
                ).SerializeToString(),
                self._background.timestamp_ns,
            )
            round_state.parts.append(part)
            self._writer = writer
            self._publish_progress()
        return writer

    def _store(self, writer: ShardWriter, round_state: RoundState, capture: Capture) -> None:
        meta = round_state.meta
        point = capture.point
        record = SampleRecord(
            sample_id=f"{meta.round:04d}-{point.index:04d}",
            round=meta.round,
            shard_sequence=writer.samples,
            grid_index=point.index,
            grid_row=point.row,
            grid_col=point.col,
            surface=meta.surface,
            planned=capture.camera_pose.model_copy(
                update={"x": point.planned_x, "y": point.planned_y, "yaw": 0.0}
            ),
            jitter_xy_m=(point.jitter_x, point.jitter_y),
            jitter_yaw_rad=point.yaw,
            camera_pose=capture.camera_pose,
            tactile_pose=capture.tactile_pose,
            contact_force_n=capture.force_n,
            camera_timestamp_ns=capture.camera.timestamp_ns,
            tactile_timestamp_ns=capture.tactile.timestamp_ns,
            camera_mm_per_px=capture.camera.mm_per_px,
            tactile_mm_per_px=capture.tactile.mm_per_px,
            camera_serial=capture.camera.serial,
            tactile_serial=capture.tactile.serial,
            quality=capture.quality,
        )
        payloads = sample_payloads(record, capture.camera.image, capture.tactile.image)
        writer.write_sample(record, payloads)  # acknowledged from here on
        self._consecutive_skips = 0
        round_state.done.add(point.index)
        self._index.sample_ids.add(record.sample_id)
        self._ack_times.append(time.monotonic())
        self.board.set_thumbnails(capture.camera.image, capture.tactile.image, record.sample_id)
        self.board.event(
            "sample",
            f"sample {record.sample_id} stored ({capture.force_n:.1f} N)",
            sample_id=record.sample_id,
            acknowledged=self._index.acknowledged,
        )
        self._publish_progress(latest_sample_id=record.sample_id)

    def _record_timing(self, writer: ShardWriter, started: float, captured: float) -> None:
        now_ns = self.rig.arm.now_ns()
        robot_s = 0.0
        if self._last_sample_clock_ns is not None:
            robot_s = (now_ns - self._last_sample_clock_ns) / 1e9
        self._last_sample_clock_ns = now_ns
        self.timings.append(
            SampleTiming(
                store_s=time.perf_counter() - captured,
                fsync_s=writer.last_fsync_s,
                capture_wall_s=captured - started,
                robot_s=robot_s,
            )
        )

    def _skip(self, point: GridPoint, reason: str) -> None:
        assert self._round is not None
        writer = self._shard_for(self._round)
        writer.write_skip(
            SkipRecord(
                round=self._round.meta.round,
                grid_index=point.index,
                reason=reason,
                timestamp_ns=self.rig.arm.now_ns(),
            )
        )
        self._round.skipped.add(point.index)
        self.board.event("skip", f"point {point.index} skipped: {reason}", grid_index=point.index)
        self._publish_progress()
        self._consecutive_skips += 1
        if self._consecutive_skips >= self.config.max_consecutive_skips:
            self._consecutive_skips = 0
            self._fault(
                REPEATED_SKIPS,
                RuntimeError(
                    f"{self.config.max_consecutive_skips} points in a row skipped; last: {reason}"
                ),
            )

    def _finish_shard(self) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        path = writer.finish()  # fsynced and renamed: finished
        if self._uploader is not None:
            self._uploader.submit(path)  # queued: the upload thread takes it from here
        self._index.shards += 1
        self.board.event("info", f"shard {path.name} finished ({writer.samples} samples)")
        self._publish_progress()

    def _rig_metadata(self) -> RigMetadata:
        rig = self.rig.config
        mount = rig.mount
        return RigMetadata(
            software_version=software_version(),
            rig=f"{rig.arm.type}/{rig.camera.type}/{rig.tactile.type}",
            clock="sim" if rig.is_sim else "unix",
            mount_offset_m=(mount.dx, mount.dy, mount.dz),
            stamp_force_n=rig.stamp.force_n,
            grid_spacing_m=self.config.grid.spacing_m,
            grid_jitter_m=self.config.grid.jitter_m,
            grid_yaw_max_rad=self.config.grid.yaw_max_rad,
            camera_shape=(256, 256),
            sim_scene=rig.sim.scene if rig.is_sim else None,
        )

    # --- operator interaction -----------------------------------------------------------------

    def _between_steps(self) -> None:
        while (command := self.board.next_command()) is not None:
            self._handle_idle_command(command)

    def _handle_idle_command(self, command: Command) -> None:
        if command.name == "stop":
            self._stop.set()
        elif command.name == "pause":
            self._pause()

    def _pause(self) -> None:
        previous = self.board.snapshot().state
        self._set_state(CollectorState.PAUSED)
        self.board.event("state", "paused by the operator")
        while not self._stop.is_set():
            command = self.board.next_command(COMMAND_POLL_S)
            if command is None:
                continue
            if command.name == "resume":
                break
            if command.name == "stop":
                self._stop.set()
        self._set_state(previous)
        self.board.event("state", "resumed")

    def _prompt(
        self,
        kind: PromptKind,
        title: str,
        message: str,
        steps: tuple[str, ...],
        needs_description: bool = False,
        fault_code: str | None = None,
    ) -> Prompt:
        return Prompt(
            id=uuid.uuid4().hex[:12],
            kind=kind,
            title=title,
            message=message,
            steps=list(steps),
            needs_description=needs_description,
            fault_code=fault_code,
            created_unix=time.time(),
        )

    def _wait_for(self, prompt: Prompt, state: CollectorState) -> PromptConfirmation:
        """Show ``prompt`` and wait for its confirmation; a stop request raises instead."""
        self._set_state(state, prompt=prompt)
        self.board.event(
            prompt.kind.value if state is CollectorState.FAULTED else "prompt",
            prompt.title,
            prompt_id=prompt.id,
            fault_code=prompt.fault_code,
        )
        if self._notifier is not None:
            self._notifier.notify(
                {
                    "text": f"SSVTP rig: {prompt.title}. {prompt.message}",
                    "prompt": prompt.id,
                    "kind": prompt.kind.value,
                    "fault_code": prompt.fault_code,
                }
            )
        while not self._stop.is_set():
            command = self.board.next_command(COMMAND_POLL_S)
            if command is None:
                continue
            if command.name == "stop":
                self._stop.set()
            elif command.name == "confirm" and command.prompt_id == prompt.id:
                answer = command.confirmation or PromptConfirmation()
                if prompt.needs_description and not answer.description:
                    self.board.event("info", "a surface reset needs a description")
                    continue
                self.board.publish(prompt=None)
                self.board.event("prompt", f"confirmed: {prompt.title}", prompt_id=prompt.id)
                return answer
        raise _StopRequestedError

    def _fault(self, advice: FaultAdvice, error: Exception | None = None) -> None:
        detail = f"{advice.title}: {error}" if error is not None else advice.title
        prompt = self._prompt(
            PromptKind.FAULT, advice.title, detail, advice.steps, fault_code=advice.code
        )
        self._wait_for(prompt, CollectorState.FAULTED)
        self._set_state(CollectorState.COLLECTING)

    def _recover(self) -> None:
        """After the operator's confirmation: clear the stop and reconnect every device."""
        while True:
            try:
                if self.rig.arm.is_connected:
                    self.rig.arm.recover()
                self.rig.disconnect()
                self.rig.connect()
                self.board.event("info", "devices reconnected")
                return
            except HardwareError as err:
                self._fault(advice_for(err), err)

    def _with_fault_recovery(self, action: Callable[[], TactileFrame]) -> TactileFrame:
        while True:
            try:
                return action()
            except HardwareError as err:
                self._fault(advice_for(err), err)
                self._recover()

    def _check_disk(self) -> None:
        while self._disk_usage(self.config.data_dir).free < self.config.min_free_bytes:
            free = self._disk_usage(self.config.data_dir).free
            self._fault(
                DISK_LOW,
                RuntimeError(
                    f"{free / 1e9:.2f} GB free, {self.config.min_free_bytes / 1e9:.2f} GB needed"
                ),
            )

    # --- status -------------------------------------------------------------------------------

    def _set_state(self, state: CollectorState, prompt: Prompt | None = None) -> None:
        previous = self.board.snapshot().state
        self.board.publish(state=state, prompt=prompt)
        if previous != state:
            self.board.event("state", f"state: {state.value}", state=state.value)

    def _publish_progress(self, latest_sample_id: str | None = None) -> None:
        index = self._index
        rate = None
        if len(self._ack_times) >= 2:
            span = self._ack_times[-1] - self._ack_times[0]
            if span > 0:
                rate = (len(self._ack_times) - 1) / span * 60.0
        remaining = max(0, self.config.target_pairs - index.acknowledged)
        changes: dict[str, object] = {
            "acknowledged": index.acknowledged,
            "skipped": index.skipped,
            "shards": index.shards,
            "rate_per_min": rate,
            "eta_s": remaining / rate * 60.0 if rate else None,
        }
        if self._round is not None:
            meta = self._round.meta
            changes["round"] = RoundProgress(
                index=meta.round,
                seed=meta.seed,
                points_total=meta.grid_points,
                points_done=len(self._round.done),
                points_skipped=len(self._round.skipped),
                description=meta.surface,
            )
        if latest_sample_id is not None:
            changes["latest_sample_id"] = latest_sample_id
        self.board.publish(**changes)

    def _update_coverage(self, current: int | None) -> None:
        if self._round is None:
            return
        xy = np.array([[p.x, p.y] for p in self._plan], dtype=np.float64).reshape(-1, 2)
        self.board.set_coverage(
            Coverage(
                region=self.config.grid.region,
                points_xy=xy,
                done=frozenset(self._round.done),
                skipped=frozenset(self._round.skipped),
                current=current,
            )
        )


def initial_status(config: CollectorConfig, rig: Rig) -> CollectorStatus:
    rc = rig.config
    now = time.time()
    return CollectorStatus(
        state=CollectorState.STARTING,
        rig=f"{rc.arm.type}/{rc.camera.type}/{rc.tactile.type}",
        clock="sim" if rc.is_sim else "unix",
        acknowledged=0,
        target=config.target_pairs,
        skipped=0,
        shards=0,
        started_unix=now,
        updated_unix=now,
    )

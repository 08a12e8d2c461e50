"""The collector's shard upload to an S3-compatible store (moto's server on loopback): while
collecting, through an outage, from two rigs into one dataset version, and a corrupted object.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

from api.app import create_app
from api.server import start_server
from collector.board import StatusBoard
from collector.daemon import CollectorDaemon, initial_status
from collector.upload import LEDGER_NAME, is_finished_shard
from dataset.download import download_version
from dataset.manifest import sha256_file
from dataset.versions import DatasetStore
from hardware.registry import make_rig
from schemas.collector import CollectorConfig, GridConfig
from schemas.object_store import S3UploadConfig
from schemas.rig import RigConfig
from schemas.shards import SHARD_DIR
from ssvtp.cli import main
from ssvtp.commands.serve import routers
from tests.s3_server import S3Server
from tests.sim_data import SMALL_REGION
from tests.training.conftest import tiny_toml_text

PER_SHARD = 6
URL = "s3://{bucket}/lab"


def _daemon(data: Path, bucket: str, rig: str, pairs: int, seed: int, **upload: Any) -> Any:
    settings = {"retry_initial_s": 0.05, "retry_max_s": 0.4, "drain_on_stop_s": 20.0, **upload}
    config = CollectorConfig(
        data_dir=data,
        target_pairs=pairs,
        seed=seed,
        auto_reset=True,
        samples_per_shard=PER_SHARD,
        grid=GridConfig(region=SMALL_REGION),
        min_free_bytes=0,
        upload=S3UploadConfig(url=URL.format(bucket=bucket), rig_id=rig, **settings),
    )
    rig_ = make_rig(RigConfig())
    board = StatusBoard(status=initial_status(config, rig_))
    return CollectorDaemon(config, rig_, board), board


def _objects(s3: S3Server, bucket: str) -> dict[str, bytes]:
    client = s3.client()
    listed = client.list_objects_v2(Bucket=bucket).get("Contents", [])
    return {o["Key"]: client.get_object(Bucket=bucket, Key=o["Key"])["Body"].read() for o in listed}


def _local_shards(data: Path) -> dict[str, str]:
    return {p.name: sha256_file(p) for p in sorted((data / SHARD_DIR).glob("*.mcap"))}


def _wait(predicate: Callable[[], bool], what: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def test_shards_are_uploaded_while_collecting(s3: S3Server, tmp_path: Path) -> None:
    s3.client().create_bucket(Bucket="lab-a")
    data = tmp_path / "data"
    daemon, board = _daemon(data, "lab-a", "rig-a", pairs=24, seed=5)
    assert daemon.run() == 0
    events = board.events_since(0, limit=500)
    uploads = [e for e in events if e.kind == "upload"]
    samples = [e for e in events if e.kind == "sample"]
    assert uploads and uploads[0].seq < samples[-1].seq  # the first shard went up mid-run
    local = _local_shards(data)
    assert len(local) >= 3
    stored = _objects(s3, "lab-a")
    assert sorted(stored) == [f"lab/rig-a/{name}" for name in local]
    for name, digest in local.items():  # byte for byte, and the local shard untouched
        assert hashlib.sha256(stored[f"lab/rig-a/{name}"]).hexdigest() == digest
    head = s3.client().head_object(Bucket="lab-a", Key=f"lab/rig-a/{next(iter(local))}")
    assert head["Metadata"]["sha256"] == next(iter(local.values()))
    ledger = json.loads((data / LEDGER_NAME).read_text())
    assert {e["shard"]: e["sha256"] for e in ledger.values()} == local
    status = board.snapshot().upload
    assert status is not None and status.pending == 0 and status.uploaded == len(local)
    assert status.target == "s3://lab-a/lab/rig-a/"

    # never an unfinished shard, and a restart uploads nothing twice
    partial = data / SHARD_DIR / "r0009_p000.mcap.inprogress"
    partial.write_bytes(b"\x89MCAP0\r\n half a shard")
    assert not is_finished_shard(partial)
    again, board = _daemon(data, "lab-a", "rig-a", pairs=24, seed=5)
    partial.unlink()  # the daemon would repair it; here the point is the uploader's rule
    assert again.run() == 0
    assert not [e for e in board.events_since(0, limit=500) if e.kind == "upload"]
    assert _local_shards(data) == local


def test_an_outage_of_the_store_loses_nothing(s3: S3Server, tmp_path: Path) -> None:
    s3.client().create_bucket(Bucket="lab-b")
    s3.stop()  # down before the first shard is finished
    data = tmp_path / "data"
    daemon, board = _daemon(data, "lab-b", "rig-a", pairs=30, seed=6)
    runner = threading.Thread(target=daemon.run)
    runner.start()

    def backlog() -> int:
        status = board.snapshot().upload
        return status.pending if status is not None and status.state == "retrying" else 0

    _wait(lambda: backlog() >= 2, "two shards waiting while the store is down")
    status = board.snapshot().upload
    assert status is not None and status.last_error and "retrying in" in status.last_error
    assert status.retry_unix is not None
    s3.start_again()
    runner.join(120)
    assert not runner.is_alive()
    local = _local_shards(data)
    assert len(local) >= 3
    stored = _objects(s3, "lab-b")
    assert {k.split("/")[-1]: hashlib.sha256(v).hexdigest() for k, v in stored.items()} == local
    status = board.snapshot().upload
    assert status is not None and status.pending == 0 and status.uploaded == len(local)
    assert status.state == "stopped" and status.last_error is None


def _collect_rig(root: Path, bucket: str, rig: str, seed: int) -> dict[str, str]:
    daemon, _ = _daemon(root / rig, bucket, rig, pairs=18, seed=seed)
    assert daemon.run() == 0
    return _local_shards(root / rig)


TINY_TOML = tiny_toml_text(batch_size=8, candidates=6, epochs=1)


def test_two_rigs_make_one_version_that_trains_and_is_served(
    s3: S3Server, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    s3.client().create_bucket(Bucket="lab-c")
    rig_a = _collect_rig(tmp_path, "lab-c", "rig-a", seed=5)
    rig_b = _collect_rig(tmp_path, "lab-c", "rig-b", seed=9)
    data = tmp_path / "trainer"
    url = URL.format(bucket="lab-c")
    assert main(["dataset", "create", url, "--data", str(data), "--test-rounds", "1"]) == 0
    vid = capsys.readouterr().out.split()[1].rstrip(":")
    manifest = DatasetStore(data).load(vid)
    expected = {f"s3/lab-c/lab/rig-a/{n}": d for n, d in rig_a.items()}
    expected.update({f"s3/lab-c/lab/rig-b/{n}": d for n, d in rig_b.items()})
    assert {s.path: s.sha256 for s in manifest.shards} == expected
    assert manifest.samples == 36 and manifest.splits.test == [1]  # round 1 of both rigs

    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    registry = tmp_path / "registry"
    argv = ["train", "--data", str(data), "--source", url, "--registry", str(registry)]
    assert main([*argv, "--config", str(config), "--test-fraction", "0.3", "--json"]) == 0
    published = json.loads(capsys.readouterr().out)
    assert {s["sha256"] for s in published["dataset"]["shards"]} == set(expected.values())

    # a mirror with the manifest alone serves the shards from the bucket
    mirror = tmp_path / "mirror"
    (mirror / "datasets" / vid).mkdir(parents=True)
    shutil.copy(data / "datasets" / vid / "manifest.json", mirror / "datasets" / vid)
    server = start_server(create_app(token="t" * 32, extra_routers=routers(mirror)))
    try:
        report = download_version(f"{server.url}/api/v1/datasets/{vid}", tmp_path / "copy")
        first = manifest.shards[0]
        part = httpx.get(
            f"{server.url}/api/v1/datasets/{vid}/files/{first.path}",
            headers={"Range": "bytes=10-19"},
        )
    finally:
        server.stop()
    assert report.samples == 36 and not list(mirror.glob("s3/**/*.mcap"))
    assert part.status_code == 206 and part.headers["etag"] == first.etag
    assert part.content == (data / first.path).read_bytes()[10:20]


def test_a_corrupted_object_is_detected(
    s3: S3Server, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    s3.client().create_bucket(Bucket="lab-d")
    local = _collect_rig(tmp_path, "lab-d", "rig-a", seed=5)
    name, digest = next(iter(local.items()))
    key = f"lab/rig-a/{name}"
    client = s3.client()
    body = bytearray(client.get_object(Bucket="lab-d", Key=key)["Body"].read())
    body[len(body) // 2] ^= 0x01  # bit rot in the store, the uploader's sha256 still attached
    client.put_object(Bucket="lab-d", Key=key, Body=bytes(body), Metadata={"sha256": digest})
    data = tmp_path / "trainer"
    url = URL.format(bucket="lab-d")
    assert main(["dataset", "create", url, "--data", str(data)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"s3://lab-d/{key} is corrupt" in err, err
    assert not DatasetStore(data).ids() and not list(data.glob("s3/**/*.part"))

    # the rig's next start finds the damaged copy and uploads it again from its shard
    daemon, board = _daemon(tmp_path / "rig-a", "lab-d", "rig-a", pairs=18, seed=5)
    assert daemon.run() == 0
    messages = [e.message for e in board.events_since(0, limit=500) if e.kind == "upload"]
    assert any(f"stored copy of {name} is bad" in m for m in messages), messages
    stored = client.get_object(Bucket="lab-d", Key=key)["Body"].read()
    assert hashlib.sha256(stored).hexdigest() == digest
    assert main(["dataset", "create", url, "--data", str(data)]) == 0

"""``ssvtp dataset download hf://...``: one folder of a ``zip -s`` archive from a Hub stand-in.

The archive is made by Info-ZIP's ``zip -s`` (ZIP64 records forced with ``-fz``) from a
generated public layout beside a larger unrelated member, and served on loopback by
:mod:`tests.hub_stand_in` the way the Hub serves a large file (resolve -> 302 -> Range).
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from dataset.errors import DownloadError, LayoutError
from dataset.hub import download_subset
from dataset.range_mirror import JOURNAL_SUFFIX, covered
from dataset.split_zip import LocalPart, open_split_zip, read_end_record
from dataset.versions import DatasetStore
from ssvtp.cli import main
from tests.hub_stand_in import ARCHIVE, COMMIT, HubStandIn, HubState, split_archive, start_hub
from tests.training.conftest import REPO, subprocess_env, tiny_toml_text

pytestmark = pytest.mark.skipif(shutil.which("zip") is None, reason="needs Info-ZIP's zip")

REPO_ID = "mlfu7/Touch-Vision-Language-Dataset"
URL = f"hf://datasets/{REPO_ID}"
PAIRS, TEST_PAIRS = 24, 6


def _local_archive(parts: list[Path]) -> zipfile.ZipFile:
    sources = [LocalPart(p) for p in parts]
    return open_split_zip(sources, read_end_record(sources[-1]))


@pytest.fixture(scope="session")
def archive(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    """(the zipped tree, the parts): read-only."""
    root = tmp_path_factory.mktemp("hub-archive")
    return root / "tree", split_archive(root, pairs=PAIRS, test_pairs=TEST_PAIRS)


@pytest.fixture
def hub(archive: tuple[Path, list[Path]]) -> Iterator[HubStandIn]:
    state = HubState()
    state.add_repo(REPO_ID, archive[1])
    server = start_hub(state)
    yield server
    server.stop()


def _subset_compressed(parts: list[Path]) -> int:
    with _local_archive(parts) as z:
        return sum(i.compress_size for i in z.infolist() if "/ssvtp/" in i.filename)


def test_split_zip_reads_every_member_of_a_zip_s_archive(
    archive: tuple[Path, list[Path]], tmp_path: Path
) -> None:
    _tree, parts = archive
    assert len(parts) > 4 and parts[-1].name == ARCHIVE  # NAME.z01 ... NAME.zip
    plain = split_archive(tmp_path, pairs=4, test_pairs=1, zip64=False, split="200k")
    for these in (parts, plain):
        assert read_end_record(LocalPart(these[-1])).disks == len(these)
        with _local_archive(these) as z:
            members = [i for i in z.infolist() if not i.is_dir()]
            assert {i.volume for i in members} != {0}  # members start on several disks
            for info in members:  # zipfile checks each CRC-32 as it reads
                source = (these[0].parent.parent / "tree" / info.filename).read_bytes()
                assert z.read(info) == source, info.filename


def test_fetches_only_the_subset_and_imports_it(
    archive: tuple[Path, list[Path]], hub: HubStandIn, tmp_path: Path
) -> None:
    tree, parts = archive
    report = download_subset(
        URL, tmp_path / "data", endpoint=hub.endpoint, cache=tmp_path / "cache", token=False
    )
    assert report.commit == COMMIT and report.parts == [p.name for p in parts]
    assert report.subset == "tvl_dataset/ssvtp/" and report.members == 3 * PAIRS + 2
    assert report.compressed_bytes == _subset_compressed(parts)
    # the subset's compressed bytes, its headers and the central directory: not the rest
    assert report.fetched_bytes == hub.state.served_bytes
    assert report.fetched_bytes <= 1.1 * report.compressed_bytes
    assert report.archive_bytes > 2.5 * report.compressed_bytes
    extracted = tmp_path / "cache" / "files" / "tvl_dataset" / "ssvtp"
    for path in (tree / "tvl_dataset" / "ssvtp").rglob("*"):
        if path.is_file():
            assert (extracted / path.relative_to(tree / "tvl_dataset/ssvtp")).read_bytes() == (
                path.read_bytes()
            )
    assert not list((tmp_path / "cache" / "parts").glob("*"))  # the part copies are gone
    imported = report.imported
    assert (imported.pairs, imported.train, imported.test) == (PAIRS, PAIRS - TEST_PAIRS, 6)
    manifest = DatasetStore(tmp_path / "data").load(imported.version)
    assert manifest.source == "imported" and manifest.samples == PAIRS

    served = hub.state.served_bytes
    again = download_subset(
        URL, tmp_path / "data", endpoint=hub.endpoint, cache=tmp_path / "cache", token=False
    )
    assert again.fetched_bytes == 0 and hub.state.served_bytes == served  # from the cache
    assert again.imported.version == imported.version and not again.imported.created


def test_resumes_after_a_dropped_connection(hub: HubStandIn, tmp_path: Path) -> None:
    hub.state.drop_after_bytes = 600_000  # inside the subset's bytes
    report = download_subset(
        URL, tmp_path / "data", endpoint=hub.endpoint, cache=tmp_path / "cache", token=False
    )
    assert report.retries >= 1 and report.imported.pairs == PAIRS
    assert hub.state.served_bytes <= 1.1 * report.compressed_bytes  # nothing fetched twice


def _cli(args: list[str], env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "ssvtp.cli", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _hub_env(hub: HubStandIn, home: Path) -> dict[str, str]:
    env = subprocess_env()
    env.update(HF_ENDPOINT=hub.endpoint, HF_HOME=str(home))
    env.pop("HF_TOKEN", None)
    env.pop("HF_ASSETS_CACHE", None)
    return env


def test_killed_midway_then_resumed_from_the_hub_cache(
    archive: tuple[Path, list[Path]], hub: HubStandIn, tmp_path: Path
) -> None:
    env = _hub_env(hub, tmp_path / "hf")
    data = tmp_path / "data"
    hub.state.rate_bytes_per_s = 400_000
    command = ["dataset", "download", URL, "--subset", "ssvtp", "--data", str(data), "--json"]
    first = _cli(command, env)
    cache = tmp_path / "hf" / "assets" / "ssvtp" / f"datasets--{REPO_ID.replace('/', '--')}"
    parts_dir = cache / COMMIT / "parts"
    deadline = time.monotonic() + 60
    held = 0
    while held < 300_000:  # journaled: these bytes survive the kill
        assert first.poll() is None, first.communicate()
        assert time.monotonic() < deadline, "the download made no progress"
        time.sleep(0.05)
        held = 0
        for journal in parts_dir.glob(f"*{JOURNAL_SUFFIX}"):
            try:
                held += covered([tuple(i) for i in json.loads(journal.read_text())["have"]])
            except (OSError, ValueError):
                continue
    first.send_signal(signal.SIGKILL)
    first.wait(10)
    assert not DatasetStore(data).ids()  # nothing imported from a half-fetched subset

    hub.state.rate_bytes_per_s = None
    second = _cli(command, env)
    out, err = second.communicate(timeout=120)
    assert second.returncode == 0, err
    report = json.loads(out)
    assert report["resumed_bytes"] >= held
    assert report["fetched_bytes"] <= report["compressed_bytes"] * 1.1 - held
    # what the kill cost: the first run's bytes after its last journal entry (half a second)
    wasted = hub.state.served_bytes - report["fetched_bytes"] - report["resumed_bytes"]
    assert wasted < 0.25 * report["compressed_bytes"]
    assert report["imported"]["pairs"] == PAIRS
    assert (cache / COMMIT / "files" / "tvl_dataset" / "ssvtp" / "train.csv").is_file()
    assert DatasetStore(data).ids() == [report["imported"]["version"]]


def test_a_flipped_byte_is_refused_naming_the_member(
    archive: tuple[Path, list[Path]], tmp_path: Path
) -> None:
    copies = tmp_path / "parts"
    copies.mkdir()
    parts = [Path(shutil.copy(p, copies / p.name)) for p in archive[1]]
    with _local_archive(parts) as z:
        info = z.getinfo("tvl_dataset/ssvtp/images_rgb/image_5_rgb.jpg")
        sources = [LocalPart(p) for p in parts]
        header = z.fp.read_at(info.header_offset, 30)  # type: ignore[union-attr]
    data_at = info.header_offset + 30 + int.from_bytes(header[26:28], "little")
    data_at += int.from_bytes(header[28:30], "little") + info.compress_size // 2
    starts = [0]
    for source in sources:
        starts.append(starts[-1] + source.size)
    disk = max(d for d in range(len(parts)) if starts[d] <= data_at)
    with parts[disk].open("r+b") as f:
        f.seek(data_at - starts[disk])
        value = f.read(1)[0]
        f.seek(data_at - starts[disk])
        f.write(bytes([value ^ 0x20]))
    state = HubState()
    state.add_repo(REPO_ID, parts)
    hub = start_hub(state)
    try:
        env = _hub_env(hub, tmp_path / "hf")
        run = _cli(["dataset", "download", URL, "--data", str(tmp_path / "data")], env)
        _, err = run.communicate(timeout=120)
    finally:
        hub.stop()
    assert run.returncode == 2  # a refusal we raise on purpose: one line, no traceback
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "tvl_dataset/ssvtp/images_rgb/image_5_rgb.jpg" in lines[0] and "CRC" in lines[0]
    assert not DatasetStore(tmp_path / "data").ids()


def test_the_downloaded_version_trains(hub: HubStandIn, tmp_path: Path) -> None:
    data = tmp_path / "data"
    report = download_subset(
        URL, data, endpoint=hub.endpoint, cache=tmp_path / "cache", token=False
    )
    config = tmp_path / "tiny.toml"
    config.write_text(tiny_toml_text(batch_size=8, candidates=6, epochs=1))
    registry = tmp_path / "registry"
    code = main(
        [
            "train",
            "--data",
            str(data),
            "--dataset-version",
            report.imported.version,
            "--registry",
            str(registry),
            "--config",
            str(config),
        ]
    )
    assert code == 0
    manifest = json.loads((registry / "v0001" / "manifest.json").read_text())
    assert manifest["dataset"]["version"] == report.imported.version
    assert {"v2t_top1", "t2v_top1"} <= set(manifest["metrics"])


def test_hub_mistakes_are_one_clear_line(archive: tuple[Path, list[Path]], tmp_path: Path) -> None:
    state = HubState()
    state.add_repo(REPO_ID, archive[1], token="hf_secret")
    hub = start_hub(state)
    try:

        def fetch(
            token: str | bool, archive: str | None = None, revision: str | None = None
        ) -> None:
            download_subset(
                URL,
                tmp_path / "data",
                endpoint=hub.endpoint,
                cache=tmp_path / "c",
                token=token,
                archive=archive,
                revision=revision,
                subset="nope",
            )

        with pytest.raises(DownloadError, match="HF_TOKEN"):
            fetch(False)
        with pytest.raises(DownloadError, match=r"no file 'other\.zip'.*--archive"):
            fetch("hf_secret", archive="other.zip")
        with pytest.raises(DownloadError, match="no revision 'v9'"):
            fetch("hf_secret", revision="v9")
        with pytest.raises(LayoutError, match=r"no folder 'nope'.*tvl_dataset/hct"):
            fetch("hf_secret")
        with pytest.raises(DownloadError, match="names a model repository"):
            download_subset(f"hf://{REPO_ID}", tmp_path / "data", endpoint=hub.endpoint)
    finally:
        hub.stop()
    assert not (tmp_path / "data").exists() or not DatasetStore(tmp_path / "data").ids()

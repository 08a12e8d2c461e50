"""``ssvtp dataset ...`` in-process: JSON output, one-line errors, releases."""

from __future__ import annotations

import hashlib
import json
import shutil
import tarfile
from pathlib import Path

import pytest

from dataset.manifest import Manifest
from ssvtp.cli import main
from tests.dataset.conftest import flip_byte


def run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> object:
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_create_list_stats_verify(data_copy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    shutil.rmtree(data_copy / "datasets")
    data = str(data_copy)
    created = run_json(capsys, "dataset", "create", "--data", data, "--test-rounds", "0")
    assert isinstance(created, dict) and created["created"] and created["samples"] == 40
    listed = run_json(capsys, "dataset", "list", "--data", data)
    assert isinstance(listed, list) and [v["id"] for v in listed] == [created["id"]]
    stats = run_json(capsys, "dataset", "stats", "--data", data)
    assert isinstance(stats, dict) and stats["test_samples"] == 16
    report = run_json(capsys, "dataset", "verify", "--data", data, created["id"][:6])
    assert isinstance(report, dict) and report["ok"]
    shard = sorted((data_copy / "shards").glob("*.mcap"))[0]
    flip_byte(shard, 5000)
    assert main(["dataset", "verify", "--data", data]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ssvtp: error: verify failed")
    assert main(["dataset", "verify", "--data", data, "--all"]) == 2


def test_unknown_version_is_a_one_line_error(
    collected: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["dataset", "stats", "--data", str(collected), "ffffffffffffffff"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no dataset version ffffffffffffffff" in err[0]


def test_release_parts_are_self_contained(
    collected: Path, version: Manifest, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "release"
    report = run_json(
        capsys,
        "dataset",
        "release",
        "--data",
        str(collected),
        "--out",
        str(out),
        "--license",
        "CC-BY-4.0",
        "--part-gb",
        str(6e6 / 1024**3),
    )
    assert isinstance(report, dict) and len(report["parts"]) >= 2
    sums: dict[str, str] = {}
    for line in (out / "SHA256SUMS").read_text().splitlines():
        digest, name = line.split("  ")
        sums[name] = digest
    seen: set[str] = set()
    for part in report["parts"]:
        assert hashlib.sha256((out / part).read_bytes()).hexdigest() == sums[part]
        with tarfile.open(out / part) as tar:  # each part opens alone
            names = tar.getnames()
        assert any(n.endswith("manifest.json") for n in names)
        assert any(n.endswith("DATASET_CARD.md") for n in names)
        seen |= {n.split("/", 1)[1] for n in names if n.endswith(".mcap")}
    assert seen == {s.path for s in version.shards}
    card = (out / "DATASET_CARD.md").read_text()
    assert "CC-BY-4.0" in card and f"Pairs: {version.samples}" in card


def test_export_and_import_commands(
    collected: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "public"
    exported = run_json(
        capsys,
        "dataset",
        "export",
        "--data",
        str(collected),
        "--format",
        "ssvtp",
        "--out",
        str(out),
    )
    assert isinstance(exported, dict) and exported["pairs"] == 40
    (out / "train.csv").unlink()
    assert main(["dataset", "import", str(out), "--data", str(tmp_path / "d")]) == 2
    assert "no train.csv" in capsys.readouterr().err
    imported = run_json(
        capsys, "dataset", "import", str(out), "--data", str(tmp_path / "d"), "--pair-by-index"
    )
    assert isinstance(imported, dict) and imported["pairs"] == 40
    assert imported["poses"].startswith("none")

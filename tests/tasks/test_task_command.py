"""``ssvtp task``: a run writes its figure and report and prints a summary; mistakes a user can
make are one line on stderr and exit status 2, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ssvtp.cli import main
from ssvtp.commands import task as task_command
from tasks.results import TaskResult
from tests.tasks.tiny_checkpoints import publish_tiny, publish_tiny_without_rotation


@pytest.fixture(scope="module")
def registry(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("task-command") / "registry"
    publish_tiny(root)
    return root


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], match: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err
    assert err.startswith("ssvtp: error: ") and match in err


def test_anomaly_run_writes_a_png_and_prints_a_summary(
    registry: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["task", "anomaly", "--checkpoint", "latest", "--registry", str(registry)]
    assert main([*argv, "--seed", "3", "--out", str(out), "--cache", str(tmp_path / "c")]) == 0
    text = capsys.readouterr().out
    assert text.splitlines()[0].startswith("anomaly ssvtp on knot_3mm seed 3 trial 0: ")
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = TaskResult.model_validate_json((out / "report.json").read_text())
    assert result.task == "anomaly" and result.seed == 3 and result.readings > 40


def test_json_output_and_a_baseline_without_checkpoint(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "diff"
    argv = ["task", "anomaly", "--method", "image_diff", "--seed", "4", "--out", str(out)]
    # no registry anywhere: the image-difference baseline loads no checkpoint
    assert main([*argv, "--data", str(tmp_path / "nodata"), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["method"] == "image_diff" and printed["report"] == str(out / "report.json")


def test_user_mistakes_are_one_line_exit_2(
    registry: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    reg = ["--registry", str(registry)]
    _one_line_error(capsys, ["task", "anomaly", *reg, "--scene", "nope"], "unknown scene preset")
    _one_line_error(capsys, ["task", "dance", *reg], "unknown task")
    _one_line_error(capsys, ["task", "follow", *reg, "--method", "x"], "unknown method")
    _one_line_error(
        capsys, ["task", "anomaly", "--data", str(tmp_path / "none")], "no checkpoint registry"
    )
    _one_line_error(capsys, ["task", "anomaly", "--registry", str(tmp_path / "missing")], "no")
    _one_line_error(
        capsys, ["task", "anomaly", *reg, "--scene", "s_cable", "--out", str(tmp_path / "o")],
        "nothing to detect",
    )  # fmt: skip
    bad_setup = tmp_path / "setup.json"
    bad_setup.write_text('{"task": "anomaly"}')
    _one_line_error(capsys, ["task", "anomaly", *reg, "--setup", str(bad_setup)], "start")


def test_follow_with_a_checkpoint_without_rotation_net_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    publish_tiny_without_rotation(tmp_path / "registry")
    argv = ["task", "follow", "--registry", str(tmp_path / "registry"), "--out", str(tmp_path)]
    _one_line_error(capsys, [*argv, "--cache", str(tmp_path / "c")], "no rotation network")


def test_a_passive_task_this_build_lacks_says_so(
    registry: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(task_command.PASSIVE_RUNNERS, "classify", "tasks.not_built:run_classify")
    _one_line_error(
        capsys, ["task", "classify", "--registry", str(registry)], "not available in this build"
    )


def test_a_version_whose_files_do_not_match_its_spec_is_one_line(
    registry: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    from schemas.training import CheckpointManifest

    bad = tmp_path / "registry"
    shutil.copytree(registry, bad)
    manifest_path = bad / "v0001" / "manifest.json"
    manifest = CheckpointManifest.model_validate_json(manifest_path.read_text())
    spec = manifest.model.model_copy(update={"embed_dim": manifest.model.embed_dim * 2})
    manifest_path.write_text(manifest.model_copy(update={"model": spec}).model_dump_json())
    argv = ["task", "anomaly", "--registry", str(bad), "--checkpoint", "v0001"]
    _one_line_error(capsys, [*argv, "--cache", str(tmp_path / "c")], "model spec builds")

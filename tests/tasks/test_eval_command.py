"""``ssvtp eval --quick`` end to end: shards from the sim collector, a tiny checkpoint trained on
them in the test, then every table, the calibration, the report files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ssvtp.cli import main
from tasks.evaluate import CELLS, TABLE_TITLES
from tasks.scene import EVAL_SEED_BASE
from tests.sim_data import collect_sim_shards
from tests.training.test_train_command import TINY_TOML


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("eval")
    data = collect_sim_shards(root / "data", 48, per_shard=8)
    config = root / "tiny.toml"
    config.write_text(TINY_TOML)
    registry = root / "registry"
    argv = ["train", "--data", str(data), "--registry", str(registry), "--config", str(config)]
    assert main([*argv, "--no-progress"]) == 0
    return data, registry


def test_eval_quick_writes_every_table_with_calibrated_thresholds(
    trained: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data, registry = trained
    out = tmp_path / "eval"
    argv = ["eval", "--quick", "--registry", str(registry), "--data", str(data), "--out", str(out)]
    assert main([*argv, "--cache", str(tmp_path / "cache")]) == 0
    printed = capsys.readouterr()
    report = json.loads((out / "report.json").read_text())
    assert report["checkpoint"] == "v0001" and report["options"]["quick"]
    assert report["calibration"]["pairs"] > 0
    methods = {(c["preset"], c["method"]) for c in report["cells"]}
    for cell in CELLS:
        assert (cell.preset, "ssvtp") in methods
        assert any(p == cell.preset and m not in ("ssvtp", "ssvtp_calibrated") for p, m in methods)
        if cell.task != "follow":
            assert (cell.preset, "ssvtp_calibrated") in methods
    calibrated = [c for c in report["cells"] if c["method"] == "ssvtp_calibrated"]
    anomaly = next(c for c in calibrated if c["task"] == "anomaly")
    assert anomaly["thresholds"]["threshold"] == pytest.approx(
        report["calibration"]["anomaly_threshold"], abs=1e-4
    )
    for cell in report["cells"]:
        assert (cell["extreme_score"] is None) == (cell["task"] == "follow")
    assert report["classification"]["n"] == 6 and report["localization"]["n"] == 2
    markdown = (out / "report.md").read_text()
    for title in TABLE_TITLES.values():
        assert title in markdown
    assert "Table IV" in markdown and "Contact localisation" in markdown
    assert "Where SSVTP falls short" in markdown
    assert "report.md" in printed.out


def test_eval_only_runs_the_named_parts_on_a_full_runs_scene_seeds(
    trained: tuple[Path, Path], tmp_path: Path
) -> None:
    _, registry = trained
    out = tmp_path / "eval"
    argv = ["eval", "--quick", "--registry", str(registry), "--only", "localisation, II"]
    assert main([*argv, "--out", str(out), "--cache", str(tmp_path / "cache")]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["options"]["parts"] == ["II", "localisation"]
    seeds = {c.preset: EVAL_SEED_BASE + i for i, c in enumerate(CELLS)}
    assert {c["preset"] for c in report["cells"]} == {c.preset for c in CELLS if c.table == "II"}
    for cell in report["cells"]:
        assert cell["scene_seed"] == seeds[cell["preset"]]
    assert report["classification"] is None and report["localization"]["n"] == 2
    markdown = (out / "report.md").read_text()
    assert TABLE_TITLES["II"] in markdown and "Contact localisation" in markdown
    assert TABLE_TITLES["I"] not in markdown and "Table IV" not in markdown
    assert "Not run (--only II,localisation): I, III, IV." in markdown


def test_eval_bad_arguments_are_one_line_errors(
    trained: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, registry = trained
    assert main(["eval", "--quick", "--registry", str(tmp_path / "nowhere")]) == 2
    assert "no checkpoint registry" in capsys.readouterr().err
    assert main(["eval", "--registry", str(registry), "--trials", "0"]) == 2
    assert "--trials" in capsys.readouterr().err
    assert main(["eval", "--registry", str(registry), "--data", str(tmp_path / "x")]) == 2
    assert "does not exist" in capsys.readouterr().err
    for only in ("V", "I,iv", ","):
        assert main(["eval", "--registry", str(registry), "--only", only]) == 2
        assert "--only takes a comma-separated list of I, II, III, IV, localisation" in (
            capsys.readouterr().err
        )

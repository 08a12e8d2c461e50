"""The paper's experiments on the sim rig: Tables I-IV and contact localisation, one checkpoint.

Every cell runs ``trials`` trials (the paper: 10) on one task scene whose seed comes from
:data:`~tasks.scene.EVAL_SEED_BASE` upwards (task presets are never collection layouts), the
trials varying the start position as the paper's did. SSVTP runs with the paper's thresholds
and, when the checkpoint's validation data is given, again with calibrated ones
(:mod:`tasks.calibration`); the baselines run once. Nothing is tuned to the scenes: the same
checkpoint, thresholds and setups for every trial.

The report states, for every cell where SSVTP falls short of the paper's SSVTP figure or does
not beat the baseline, how its trials failed (stopped off the target, never stopped, lost the
feature), counted from the runs themselves.
"""

from __future__ import annotations

import statistics
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, field_validator

from hardware.registry import Rig
from schemas.files import atomic_write_bytes
from tasks.anomaly import run_anomaly
from tasks.calibration import Calibration
from tasks.classify import ClassificationEvaluation, evaluate_classification
from tasks.follow import run_follow
from tasks.localize import LocalizationEvaluation, PatchMethod, evaluate_localization
from tasks.perception import Perception
from tasks.results import TaskResult
from tasks.scene import EVAL_SEED_BASE, make_scene_rig
from tasks.search import run_search

SlidingTask = Literal["anomaly", "search", "follow"]
Part = Literal["I", "II", "III", "IV", "localisation"]
PARTS: tuple[Part, ...] = ("I", "II", "III", "IV", "localisation")
Progress = Callable[[str], None]


@dataclass(frozen=True)
class Cell:
    """One column of Tables I-III: a task on a scene, with the paper's figures per method."""

    table: str
    column: str
    task: SlidingTask
    preset: str
    paper: dict[str, float]  # method -> successes of 10 (I, II) or mean % completed (III)
    paper_sd: dict[str, float] | None = None


BASELINE: dict[str, str] = {"anomaly": "image_diff", "search": "anomaly", "follow": "ellipse"}
METHOD_NAMES: dict[str, str] = {
    "image_diff": "Image diff",
    "anomaly": "Anomaly det.",
    "ellipse": "Ellipse fit",
    "ssvtp": "SSVTP (paper thresholds)",
    "ssvtp_calibrated": "SSVTP (calibrated thresholds)",
}


def method_name(method: str, task: str) -> str:
    """The report's name of a method; following has no threshold to qualify SSVTP by."""
    return "SSVTP" if task == "follow" and method == "ssvtp" else METHOD_NAMES[method]


TABLE_TITLES: dict[str, str] = {
    "I": "Table I: anomaly detection, successes of the trials",
    "II": "Table II: feature search, successes of the trials",
    "III": "Table III: edge following, % of the feature followed (mean +- sd)",
}
CELLS: tuple[Cell, ...] = (
    Cell("I", "Knot 3mm", "anomaly", "knot_3mm", {"image_diff": 9, "ssvtp": 9}),
    Cell("I", "Knot 1mm", "anomaly", "knot_1mm", {"image_diff": 0, "ssvtp": 8}),
    Cell("I", "Lump", "anomaly", "lump", {"image_diff": 2, "ssvtp": 5}),
    Cell("II", "Zipper", "search", "zipper_towels", {"anomaly": 0, "ssvtp": 10}),
    Cell("II", "Garment", "search", "dress_ruffle", {"anomaly": 1, "ssvtp": 10}),
    Cell("II", "Button", "search", "blouse_button", {"anomaly": 5, "ssvtp": 10}),
    Cell(
        "III", "S-shaped cable", "follow", "s_cable",
        {"ellipse": 12.7, "ssvtp": 78.7}, {"ellipse": 24.0, "ssvtp": 3.4},
    ),
    Cell(
        "III", "Dress seam", "follow", "dress_seam",
        {"ellipse": 43.1, "ssvtp": 92.2}, {"ellipse": 35.4, "ssvtp": 23.3},
    ),
    Cell(
        "III", "Shirt seam", "follow", "shirt_seam",
        {"ellipse": 18.8, "ssvtp": 92.4}, {"ellipse": 9.6, "ssvtp": 19.1},
    ),
)  # fmt: skip
PAPER_TABLE_IV: dict[str, tuple[float, str, int]] = {
    "edge": (75.0, "corner", 36),
    "corner": (93.0, "edge", 30),
    "interior": (74.0, "edge", 43),
    "overall": (80.0, "-", 109),
}


class EvalOptions(BaseModel):
    trials: int = Field(10, ge=1)
    seed: int = Field(0, ge=0, description="offset of the scene seeds from EVAL_SEED_BASE")
    localization_queries: int = Field(50, ge=1)
    localization_patches: PatchMethod = Field(
        "dense", description="patch embeddings: one trunk pass per rotation, or window by window"
    )
    classification_queries: int = Field(108, ge=1)
    classification_scenes: int = Field(2, ge=1)
    figures: bool = True
    quick: bool = False
    parts: tuple[Part, ...] = Field(
        PARTS, min_length=1, description="what runs: Tables I-IV and the localisation, or some"
    )

    @field_validator("parts")
    @classmethod
    def _in_report_order(cls, parts: tuple[Part, ...]) -> tuple[Part, ...]:
        return tuple(part for part in PARTS if part in parts)

    @classmethod
    def quick_run(cls, seed: int = 0, parts: tuple[Part, ...] = PARTS) -> EvalOptions:
        """The smoke run the tests use: every cell and table once, a handful of queries."""
        return cls(
            trials=1,
            seed=seed,
            localization_queries=2,
            classification_queries=6,
            classification_scenes=1,
            figures=False,
            quick=True,
            parts=parts,
        )


class CellResult(BaseModel):
    table: str
    column: str
    task: str
    preset: str
    scene_seed: int
    method: str
    trials: int
    successes: int | None = None  # Tables I, II
    mean_percent: float | None = None  # Table III
    sd_percent: float | None = None
    paper: float | None = None
    paper_sd: float | None = None
    failure_modes: dict[str, int] = Field(default_factory=dict)
    thresholds: dict[str, float] = Field(default_factory=dict)
    extreme_score: float | None = Field(
        None,
        description="median over trials of the slide's lowest (anomaly) or highest (search) "
        "score: how near the threshold the detector came",
    )
    runs: list[TaskResult] = Field(default_factory=list)


class EvalReport(BaseModel):
    checkpoint: str
    backbone: str
    dataset_version: str | None
    options: EvalOptions
    calibration: dict[str, Any] | None
    cells: list[CellResult]
    localization: LocalizationEvaluation | None  # None: not among the options' parts
    classification: ClassificationEvaluation | None
    shortfalls: list[str]
    wall_s: float


# --- running ----------------------------------------------------------------------------------


def failure_mode(result: TaskResult) -> str:
    """How a trial went, in the words of the report."""
    reason = str(result.details.get("stop_reason", "?"))
    if result.task == "follow":
        share = result.score or 0.0
        return "followed >= 90 %" if share >= 0.9 else f"stopped: {reason}"
    if result.success:
        return "success"
    if reason == "policy":
        return "stopped off the target"
    if reason == "path_end":
        return "never confirmed (ran off the path)"
    return f"stopped: {reason}"


def _run_cell_method(
    perception: Perception,
    cell: Cell,
    method: str,
    scene_seed: int,
    options: EvalOptions,
    out_dir: Path,
    calibration: Calibration | None,
    base_rig: Callable[[str, int], Rig],
    progress: Progress,
) -> CellResult:
    runs: list[TaskResult] = []
    calibrated = method == "ssvtp_calibrated"
    runner_method = "ssvtp" if calibrated else method
    for trial in range(options.trials):
        rig = base_rig(cell.preset, scene_seed)
        figure_dir = (
            out_dir / "figures" / f"{cell.preset}-{method}"
            if (options.figures and trial == 0)
            else None
        )
        if cell.task == "anomaly":
            threshold = calibration.anomaly_threshold if calibrated and calibration else None
            result = run_anomaly(
                perception, rig, trial=trial, method=runner_method,  # type: ignore[arg-type]
                threshold=threshold, out_dir=figure_dir,
            )  # fmt: skip
        elif cell.task == "search":
            reference = calibration.reference_tactile if calibrated and calibration else None
            result = run_search(
                perception, rig, trial=trial, method=runner_method,  # type: ignore[arg-type]
                reference_tactile=reference, out_dir=figure_dir,
            )  # fmt: skip
        else:
            result = run_follow(
                perception, rig, trial=trial, method=runner_method,  # type: ignore[arg-type]
                out_dir=figure_dir,
            )  # fmt: skip
        result = result.model_copy(update={"method": method})
        runs.append(result)
        outcome = (
            f"{100 * (result.score or 0.0):.0f} % followed"
            if cell.task == "follow"
            else ("success" if result.success else failure_mode(result))
        )
        name = method_name(method, cell.task)
        progress(f"table {cell.table} {cell.column}: {name} trial {trial}: {outcome}")
    paper_key = "ssvtp" if calibrated else method
    out = CellResult(
        table=cell.table,
        column=cell.column,
        task=cell.task,
        preset=cell.preset,
        scene_seed=scene_seed,
        method=method,
        trials=len(runs),
        paper=cell.paper.get(paper_key),
        paper_sd=(cell.paper_sd or {}).get(paper_key),
        failure_modes=dict(Counter(failure_mode(r) for r in runs)),
        thresholds=runs[0].thresholds if runs else {},
        runs=runs,
    )
    out.extreme_score = extreme_score(cell.task, runs)
    if cell.task == "follow":
        shares = [100.0 * (r.score or 0.0) for r in runs]
        out.mean_percent = statistics.fmean(shares)
        out.sd_percent = statistics.pstdev(shares) if len(shares) > 1 else 0.0
    else:
        out.successes = sum(1 for r in runs if r.success)
    return out


def extreme_score(task: str, runs: list[TaskResult]) -> float | None:
    """Median over trials of the lowest (anomaly: similarity or, for image diff, the distance's
    highest) or highest (search) per-reading score; None for following."""
    if task == "follow":
        return None
    extremes = []
    for run in runs:
        scores = [s for s in run.details.get("scores", []) if s is not None]
        if not scores:
            continue
        fire_below = task == "anomaly" and run.method != "image_diff"
        extremes.append(min(scores) if fire_below else max(scores))
    return float(statistics.median(extremes)) if extremes else None


def methods_for(cell: Cell, calibrated: bool, has_rotation: bool = True) -> list[str]:
    """The baseline, SSVTP, and SSVTP calibrated where a threshold exists; following needs the
    rotation network (a checkpoint without one runs the baseline only, and the report says so)."""
    if cell.task == "follow" and not has_rotation:
        return [BASELINE[cell.task]]
    methods = [BASELINE[cell.task], "ssvtp"]
    if calibrated and cell.task in ("anomaly", "search"):
        methods.append("ssvtp_calibrated")
    return methods


def passive_seed(seed: int) -> int:
    """The first scene seed of the passive tasks under ``--seed``: Table IV's towels scenes
    from here, the localisation's from here + 10 (the cells' scenes start at + 0)."""
    return EVAL_SEED_BASE + seed * 100 + 50


def run_evaluation(
    perception: Perception,
    out_dir: Path,
    options: EvalOptions,
    *,
    calibration: Calibration | None = None,
    cells: Sequence[Cell] = CELLS,
    rig_factory: Callable[[str, int], Rig] = make_scene_rig,
    progress: Progress = lambda line: None,
) -> EvalReport:
    """Run the cells, the classification and the localisation that ``options.parts`` names;
    write the report files. A part left out changes no other part's scene seeds."""
    start = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    results: list[CellResult] = []
    for index, cell in enumerate(cells):
        if cell.table not in options.parts:
            continue
        scene_seed = EVAL_SEED_BASE + options.seed * 100 + index
        has_rotation = perception.checkpoint.rotation is not None
        for method in methods_for(cell, calibration is not None, has_rotation):
            results.append(
                _run_cell_method(
                    perception, cell, method, scene_seed, options, out_dir, calibration,
                    rig_factory, progress,
                )
            )  # fmt: skip
    first_passive = passive_seed(options.seed)
    classification = localization = None
    if "IV" in options.parts:
        progress("table IV: towel classification")
        classification = evaluate_classification(
            perception,
            rig_factory,
            n_queries=options.classification_queries,
            scenes=options.classification_scenes,
            seed=first_passive,
            out_dir=out_dir / "figures" if options.figures else None,
        )
    if "localisation" in options.parts:
        progress("contact localisation")
        localization = evaluate_localization(
            perception,
            rig_factory,
            n_queries=options.localization_queries,
            seed=first_passive + 10,
            out_dir=out_dir / "figures",
            figures_per_scene=1,
            method=options.localization_patches,
        )
    manifest = perception.checkpoint.manifest
    report = EvalReport(
        checkpoint=manifest.version,
        backbone=manifest.model.backbone,
        dataset_version=manifest.dataset.version,
        options=options,
        calibration=calibration.summary() if calibration else None,
        cells=results,
        localization=localization,
        classification=classification,
        shortfalls=shortfalls(results, classification, perception.checkpoint.rotation is not None),
        wall_s=time.monotonic() - start,
    )
    write_report(report, out_dir)
    return report


# --- judging and writing ----------------------------------------------------------------------


def _scaled(result: CellResult) -> float:
    """Successes scaled to 10 trials (the paper's), or the mean %: comparable to the paper."""
    if result.successes is not None:
        return 10.0 * result.successes / max(1, result.trials)
    return result.mean_percent or 0.0


def shortfalls(
    cells: list[CellResult],
    classification: ClassificationEvaluation | None,
    has_rotation: bool = True,
) -> list[str]:
    """One line per place where SSVTP misses the paper's SSVTP figure or the baseline."""
    lines: list[str] = []
    if not has_rotation and any(c.table == "III" for c in cells):
        lines.append("Table III: not run for SSVTP: the checkpoint has no rotation network")
    by_cell: dict[tuple[str, str], dict[str, CellResult]] = {}
    for result in cells:
        by_cell.setdefault((result.table, result.column), {})[result.method] = result
    for (table, column), methods in by_cell.items():
        baseline = next(methods[m] for m in methods if m not in ("ssvtp", "ssvtp_calibrated"))
        for name in ("ssvtp", "ssvtp_calibrated"):
            if name not in methods:
                continue
            result = methods[name]
            misses = []
            if result.paper is not None and _scaled(result) < result.paper:
                misses.append(f"below the paper's {result.paper:g}")
            if _scaled(result) <= _scaled(baseline):
                base_name = method_name(baseline.method, baseline.task)
                misses.append(f"not above {base_name} ({_figure(baseline)})")
            if misses:
                modes = ", ".join(f"{k}: {v}" for k, v in sorted(result.failure_modes.items()))
                near = ""
                if result.extreme_score is not None and "threshold" in result.thresholds:
                    word = "lowest" if result.task == "anomaly" else "highest"
                    near = (
                        f"; the slide's {word} score (median over trials) "
                        f"{result.extreme_score:.3f} against the threshold "
                        f"{result.thresholds['threshold']:.3f}"
                    )
                lines.append(
                    f"Table {table}, {column}, {method_name(name, result.task)}: "
                    f"{_figure(result)}, "
                    f"{' and '.join(misses)}; trials: {modes}{near}"
                )
    if (
        classification is not None
        and classification.accuracy is not None
        and 100 * classification.accuracy < 80.0
    ):
        lines.append(
            f"Table IV: overall accuracy {100 * classification.accuracy:.0f} % "
            "below the paper's 80 %"
        )
    return lines


def _figure(result: CellResult) -> str:
    if result.successes is not None:
        return f"{result.successes}/{result.trials}"
    return f"{result.mean_percent:.1f} +- {result.sd_percent:.1f}"


def _paper_figure(result: CellResult) -> str:
    if result.paper is None:
        return "-"
    if result.successes is not None:
        return f"{result.paper:g}/10"
    return f"{result.paper:.1f} +- {result.paper_sd or 0.0:.1f}"


def _cells_table(cells: list[CellResult], table: str, title: str) -> list[str]:
    rows = [c for c in cells if c.table == table]
    columns = list(dict.fromkeys(c.column for c in rows))
    methods = list(dict.fromkeys(c.method for c in rows))
    out = [f"## {title}", "", "| method | " + " | ".join(columns) + " |"]
    out.append("|---" * (len(columns) + 1) + "|")
    task = rows[0].task if rows else ""
    for method in methods:
        by_column = {c.column: c for c in rows if c.method == method}
        values = [
            f"{_figure(by_column[col])} ({_paper_figure(by_column[col])})"
            if col in by_column
            else "-"
            for col in columns
        ]
        out.append(f"| {method_name(method, task)} | " + " | ".join(values) + " |")
    out.append("")
    return out


def _classification_table(cls: ClassificationEvaluation) -> list[str]:
    out = [
        f"## Table IV: towel classification (N = {cls.n})",
        "",
        "| category | accuracy % (paper) | primary confusor (paper) | N (paper) |",
        "|---|---|---|---|",
    ]
    for name, stats in cls.per_class.items():
        paper = PAPER_TABLE_IV.get(name)
        acc = stats.get("accuracy")
        acc_text = "-" if acc is None else f"{100 * float(acc):.0f}"
        out.append(
            f"| {name} | {acc_text} ({paper[0]:g}) | {stats.get('primary_confusor') or '-'} "
            f"({paper[1]}) | {stats.get('n', '-')} ({paper[2]}) |"
            if paper
            else f"| {name} | {acc_text} | {stats.get('primary_confusor') or '-'} | "
            f"{stats.get('n', '-')} |"
        )
    overall = "-" if cls.accuracy is None else f"{100 * cls.accuracy:.0f}"
    out += [f"| overall | {overall} (80) | - | {cls.n} (109) |", ""]
    return out


def render_markdown(report: EvalReport) -> str:
    out = [
        f"# SSVTP evaluation on the sim rig: checkpoint {report.checkpoint}",
        "",
        f"Backbone {report.backbone}, trained on dataset version {report.dataset_version}; "
        f"{report.options.trials} trial(s) per cell, scene seeds from {EVAL_SEED_BASE} "
        f"(task presets: never a collection layout); wall time {report.wall_s:.0f} s."
        + (" Quick smoke run: not a result." if report.options.quick else ""),
        "",
        "Cells read ours (the paper's).",
        "",
    ]
    if report.calibration:
        out += [f"Calibrated thresholds: {report.calibration}", ""]
    skipped = [part for part in PARTS if part not in report.options.parts]
    if skipped:
        out += [f"Not run (--only {','.join(report.options.parts)}): {', '.join(skipped)}.", ""]
    for table, title in TABLE_TITLES.items():
        if table in report.options.parts:
            out += _cells_table(report.cells, table, title)
    if report.classification is not None:
        out += _classification_table(report.classification)
    if report.localization is not None:
        loc = report.localization
        out += [
            f"## Contact localisation ({loc.n} queries)",
            "",
            f"Top-1 patch hit {100 * loc.top1:.0f} %, top-5 {100 * loc.top5:.0f} % "
            f"(chance top-1 about {100 * loc.chance_top1:.1f} %), median error "
            f"{loc.median_error_cm:.1f} cm. The paper shows heatmaps only; see figures/.",
            "",
        ]
    out += [
        "## Where SSVTP falls short",
        "",
    ]
    out += [f"- {line}" for line in report.shortfalls] or ["- nowhere"]
    out.append("")
    return "\n".join(out)


def write_report(report: EvalReport, out_dir: Path) -> None:
    atomic_write_bytes(out_dir / "report.json", report.model_dump_json(indent=2).encode())
    atomic_write_bytes(out_dir / "report.md", render_markdown(report).encode())

"""What one task run reports: one model for every task, written to report.json as it is."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

TaskName = Literal["anomaly", "search", "follow", "localize", "classify"]
TASK_NAMES: tuple[str, ...] = ("anomaly", "search", "follow", "localize", "classify")


class TaskResult(BaseModel):
    """One run of one method (SSVTP or a baseline) on one scene."""

    model_config = ConfigDict(extra="forbid")

    task: TaskName
    method: str = Field(description="'ssvtp' or a baseline's name, e.g. 'image_diff', 'ellipse'")
    preset: str
    seed: int
    success: bool | None = Field(
        None, description="the paper's success criterion from the sim's ground truth; None: n/a"
    )
    score: float | None = Field(
        None, description="a task's number: share of the feature followed, localisation error..."
    )
    stopped_at: tuple[float, float] | None = Field(None, description="workspace x, y (m)")
    trajectory: list[tuple[float, float]] = Field(
        default_factory=list, description="tactile contact centre at each reading, x, y (m)"
    )
    readings: int = 0
    duration_s: float = Field(0.0, description="robot (sim clock) time of the run")
    thresholds: dict[str, float] = Field(default_factory=dict)
    details: dict[str, Any] = Field(default_factory=dict)
    figure: str | None = Field(None, description="path of the trajectory / heatmap PNG")

"""Feature search from a visual query (paper IV-D, V-A "Feature Search").

The rig's camera first takes the query image over the setup's capture point (as an operator
would photograph the zipper or a button), which the vision encoder embeds. The sensor then
slides along the setup's path; every tactile embedding's cosine similarity to the query is
scored by :class:`~tasks.primitives.FeatureSearch` (m2 = 0.6, n2 = 60, 20 % speed while
confirming). The paper's baseline (``method="anomaly"``) slides the same path with anomaly
detection (:class:`~tasks.primitives.AnomalyDetector`, the anomaly task's parameters), which
stops on the first distractor that differs from its surroundings.

``reference_tactile`` (training tactile embeddings) switches to the original code's adaptive
threshold (:func:`~tasks.primitives.adaptive_search_threshold`) when no threshold is given.

Success (ground truth): stopped, confirmed, with a target under the footprint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from hardware.registry import Rig
from tasks.anomaly import decision_command, embedding_anomaly_policy, slide_to_stop
from tasks.errors import TaskError
from tasks.perception import U8, Perception, trial_background
from tasks.primitives import AnomalyDetector, FeatureSearch, adaptive_search_threshold
from tasks.results import TaskResult
from tasks.sim_setups import sim_setup
from tasks.sliding import (
    Command,
    Policy,
    Reading,
    SlideConfig,
    TaskSetup,
    capture_camera,
    rig_session,
)

F32 = npt.NDArray[np.float32]
SearchMethod = Literal["ssvtp", "anomaly"]
SEARCH_METHODS: tuple[str, ...] = ("ssvtp", "anomaly")


def search_policy(
    perception: Perception, search: FeatureSearch, background: U8 | None = None
) -> Policy:
    def policy(reading: Reading) -> Command:
        frame = reading.frame
        embedding = perception.embed_tactile(frame.image, frame.mm_per_px, background)
        return decision_command(search.update(embedding))

    return policy


def run_search(
    perception: Perception,
    rig: Rig,
    setup: TaskSetup | None = None,
    *,
    trial: int = 0,
    method: SearchMethod = "ssvtp",
    threshold: float | None = None,
    confirm: int | None = None,
    reference_tactile: F32 | None = None,
    slide_config: SlideConfig | None = None,
    out_dir: Path | None = None,
) -> TaskResult:
    """One feature-search trial; ``setup`` defaults to the sim's trial ``trial``.

    ``threshold``/``confirm`` are m2/n2 for ``ssvtp`` (0.6, 60); for ``anomaly`` they default
    to the anomaly task's m1/n1 (0.3, 20) with its 40-reading window.
    """
    if method not in SEARCH_METHODS:
        raise TaskError(f"unknown search method {method!r}; choose {', '.join(SEARCH_METHODS)}")
    details_extra: dict[str, float | str] = {}
    with rig_session(rig):
        setup = setup or sim_setup("search", rig, trial)
        if method == "ssvtp":
            if setup.shot is None:
                raise TaskError("feature search needs a query capture point (setup.shot)")
            query_frame = capture_camera(rig, setup.shot)
            query = perception.embed_camera(query_frame.image, query_frame.mm_per_px)
            if threshold is not None:
                m = threshold
            elif reference_tactile is not None:
                m = adaptive_search_threshold(query, reference_tactile)
                details_extra["threshold_rule"] = "adaptive"
            else:
                m = 0.6
            n = 60 if confirm is None else confirm
            background = trial_background(perception, rig, setup.start, setup.yaw)
            policy = search_policy(perception, FeatureSearch(query, m, n), background)
            thresholds = {"threshold": m, "confirm": float(n)}
        else:
            m = 0.3 if threshold is None else threshold
            n = 20 if confirm is None else confirm
            background = trial_background(perception, rig, setup.start, setup.yaw)
            policy = embedding_anomaly_policy(perception, AnomalyDetector(40, m, n), background)
            thresholds = {"history": 40.0, "threshold": m, "confirm": float(n)}
        return slide_to_stop(
            "search", method, rig, setup, policy, thresholds, slide_config, out_dir, details_extra
        )

"""A labelled contact sheet of simulated camera/tactile pairs, one per feature kind.

Each pair: a one-object surface (``scenes.single_object_surface``), the camera centred on the
feature, the pad stamped there at 20 N (force solved from the contact model). Everything comes
from the seed, and PNG encoding is deterministic, so the same seed writes identical bytes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from hardware.sim.camera import render_camera
from hardware.sim.scenes import FEATURE_KINDS, single_object_surface
from hardware.sim.world import SimWorld
from schemas.rig import RigConfig

STAMP_FORCE_N = 20.0
COLUMNS = 4
LABEL_H = 22


def _pair_tile(kind: str, seed: int) -> tuple[npt.NDArray[np.uint8], float]:
    world = SimWorld(RigConfig())
    world.new_round(seed)
    surface, (x, y) = single_object_surface(kind, seed)
    world.surface = surface
    world._layout_version += 1  # new surface: drop the cached contact patch
    # the camera centred on the feature itself (as the collector does before stamping), noiseless
    cam = render_camera(surface, x, y, 0.0, world.round.camera, None)
    z = world.pad_height_for_force(x, y, 0.0, STAMP_FORCE_N)
    world.tcp = world.tcp.model_copy(update={"x": x, "y": y, "z": z, "yaw": 0.0})
    tac, force = world.render_tactile()
    cam_rgb = cv2.cvtColor(
        cv2.resize(cam, (240, 240), interpolation=cv2.INTER_AREA), cv2.COLOR_GRAY2RGB
    )
    tac_crop = tac[40:280]  # central 240 x 240 of the 320 x 240 frame
    body = np.concatenate([cam_rgb, tac_crop], axis=1)
    bar = np.full((LABEL_H, body.shape[1], 3), 255, np.uint8)
    cv2.putText(
        bar,
        f"{kind}  {force:.1f} N",
        (4, 16),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    return np.concatenate([bar, body], axis=0), force


def write_contact_sheet(path: Path, seed: int) -> dict[str, Any]:
    """Write the sheet to ``path`` (PNG); returns what was written."""
    tiles = []
    forces = {}
    for kind in FEATURE_KINDS:
        tile, force = _pair_tile(kind, seed)
        tiles.append(tile)
        forces[kind] = round(force, 2)
    th, tw = tiles[0].shape[:2]
    rows = (len(tiles) + COLUMNS - 1) // COLUMNS
    sheet = np.full((rows * (th + 4), COLUMNS * (tw + 4), 3), 40, np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, COLUMNS)
        sheet[r * (th + 4) : r * (th + 4) + th, c * (tw + 4) : c * (tw + 4) + tw] = tile
    ok, buf = cv2.imencode(".png", sheet[:, :, ::-1])
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buf.tobytes())
    return {
        "pairs": len(tiles),
        "path": str(path),
        "kinds": list(FEATURE_KINDS),
        "forces_n": forces,
    }

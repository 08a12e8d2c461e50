"""Hand-made folders in the public SSVTP/TVL layout, as the published release lays them out."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

U8 = npt.NDArray[np.uint8]


def webcam_frame(
    i: int, width: int = 640, height: int = 360, rng: np.random.Generator | None = None
) -> U8:
    """A whole webcam frame (RGB) with a disc in the centre; ``rng`` adds sensor-like noise,
    which makes the JPEG about as large as a real frame's."""
    frame = np.full((height, width, 3), 40, np.uint8)
    cv2.circle(frame, (width // 2, height // 2), 30 + i, (10 * i % 255, 200, 90), -1)
    if rng is not None:
        noise = rng.integers(-12, 13, frame.shape, dtype=np.int16)
        frame = np.clip(frame.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    return frame


def tactile_image(i: int) -> U8:
    tac = np.zeros((320, 240, 3), np.uint8)  # RGB
    tac[..., 0] = 200  # red
    tac[..., 2] = 20 + i % 200
    return tac


def public_folder(
    root: Path,
    n_train: int = 4,
    n_test: int = 2,
    swap: set[int] | None = None,
    frame_size: tuple[int, int] = (640, 360),
    noise_seed: int | None = None,
) -> Path:
    """A hand-made folder in the public layout: webcam frames, portrait tactile JPEGs (written
    by a standard RGB encoder), train.csv with url,tactile,caption, test.csv with url,caption,
    and the release's text/labels_{i}.txt."""
    (root / "images_rgb").mkdir(parents=True)
    (root / "images_tac").mkdir()
    (root / "text").mkdir()
    rng = np.random.default_rng(noise_seed) if noise_seed is not None else None
    train, test = ["url,tactile,caption"], ["url,caption"]
    for i in range(n_train + n_test):
        rgb, tac = webcam_frame(i, *frame_size, rng=rng), tactile_image(i)
        if swap and i in swap:
            rgb, tac = tac, rgb
        cv2.imwrite(str(root / f"images_rgb/image_{i}_rgb.jpg"), rgb[..., ::-1])
        cv2.imwrite(str(root / f"images_tac/image_{i}_tac.jpg"), tac[..., ::-1])
        caption = f"cloth {i}" if i < n_train else f"seam {i}"
        (root / f"text/labels_{i}.txt").write_text(caption + "\n")
        if i < n_train:
            train.append(f"images_rgb/image_{i}_rgb.jpg,images_tac/image_{i}_tac.jpg,{caption}")
        else:
            test.append(f"images_rgb/image_{i}_rgb.jpg,{caption}")
    (root / "train.csv").write_text("\n".join(train) + "\n")
    (root / "test.csv").write_text("\n".join(test) + "\n")
    return root

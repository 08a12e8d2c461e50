"""Export to and import from the public SSVTP/TVL layout.

The layout (REFERENCE.md, "The public dataset")::

    images_rgb/image_{i}_rgb.jpg   camera (the public release: whole webcam frames)
    images_tac/image_{i}_tac.jpg   tactile, portrait 240 wide x 320 high
    train.csv                      url,tactile,caption   (paths relative to the folder)
    test.csv                       url,caption           (tactile derived from the url's index)

Export writes our camera crop (256 x 256 grayscale, twice the tactile field) as a grayscale JPEG
and the tactile image as an RGB JPEG, train rounds to train.csv and held-out rounds to test.csv,
and ``ssvtp_export.json`` saying what the files are. Each JPEG written is a fixed point of the
codec (re-encoding its decoded pixels gives the same bytes), so export -> import -> export
reproduces every file byte for byte with the same OpenCV build.

Import reads either that or the public release:

- camera: the whole frame is cut to a centred square of ``camera_crop`` x the frame's long side
  (default 0.30: twice the 0.15 the original code cropped for the tactile-sized view), converted
  to grayscale and area-resized to 256 x 256; our own export (marker file) is taken as it is;
- tactile colour order: files are assumed to be ordinary RGB JPEGs (``tactile_order="rgb"``);
  ``"bgr"`` is for files written from OpenCV BGR arrays as if they were RGB (red and blue
  swapped), which the release is known to contain;
- swapped folders: a pair whose images_rgb file has the tactile shape (320 x 240, portrait) while
  its images_tac file does not is swapped back, and the report names every such pair;
- the tactile path of a test.csv row comes from the url's file name (``image_{i}_rgb.jpg`` ->
  ``images_tac/image_{i}_tac.jpg``), never from replacing "rgb" in the whole path, so a dataset
  folder whose own path contains "rgb" or "tac" imports correctly;
- a listed file that is missing, or (pairing by index) an image without its partner, stops the
  import with a message naming the files, unless ``allow_unpaired`` skips them (reported).

Imported samples carry no poses: their records say ``source="imported"``, ``poses_known=False``
(pose, force and time fields are zero placeholders), and keep the caption and the original
file name. They are written as shards of our format under ``DATA_DIR/imports/<name>/`` (never
under ``shards/``, which the collector resumes from), train rows in rounds of ``round_size`` in
file order and test rows in rounds of their own, and the import creates a version whose
held-out rounds are exactly the test.csv rows.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import re
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel
from tqdm import tqdm  # type: ignore[import-untyped]

from dataset.errors import DatasetError, LayoutError
from dataset.manifest import Manifest
from dataset.reader import ShardReader
from dataset.shard_writer import write_shard
from dataset.versions import IMPORTS_DIR, create_version
from schemas.geometry import Pose
from schemas.shards import QualityFlags, RigMetadata, RoundMetadata, SampleRecord, shard_name

U8 = npt.NDArray[np.uint8]

RGB_DIR = "images_rgb"
TAC_DIR = "images_tac"
TRAIN_CSV = "train.csv"
TEST_CSV = "test.csv"
MARKER = "ssvtp_export.json"
CAMERA_PX = 256
CAMERA_MM_PER_PX = 0.125  # nominal: 32 mm, twice the tactile long side
TACTILE_SHAPE = (320, 240, 3)
TACTILE_MM_PER_PX = 0.05
DEFAULT_CAMERA_CROP = 0.30
JPEG_QUALITY = 95
SAMPLES_PER_SHARD = 100
_RGB_NAME = re.compile(r"^image_(\d+)_rgb\.(jpe?g|png)$", re.IGNORECASE)
_TAC_NAME = re.compile(r"^image_(\d+)_tac\.(jpe?g|png)$", re.IGNORECASE)

TactileOrder = Literal["rgb", "bgr"]


# --- JPEG ---------------------------------------------------------------------------------------


def stable_jpeg(image: U8, quality: int = JPEG_QUALITY, max_rounds: int = 40) -> bytes:
    """JPEG bytes whose decoded pixels re-encode to the same bytes.

    Re-encoding a decoded JPEG drifts by rounding for a few rounds and then stops changing;
    writing the converged file makes an exported dataset survive import -> export unchanged.
    ``image``: (H, W) grayscale or (H, W, 3) RGB.
    """
    pixels = image if image.ndim == 2 else np.ascontiguousarray(image[..., ::-1])  # to BGR
    params = [cv2.IMWRITE_JPEG_QUALITY, quality]
    if pixels.ndim == 3:
        params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
    data = _encode(pixels, params)
    for _ in range(max_rounds):
        decoded = np.asarray(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED))
        again = _encode(decoded.astype(np.uint8, copy=False), params)
        if again == data:
            break
        data = again
    return data


def _encode(pixels: U8, params: list[int]) -> bytes:
    ok, buffer = cv2.imencode(".jpg", pixels, params)
    if not ok:
        raise DatasetError("JPEG encoding failed")
    return bytes(buffer.tobytes())


def _decode(path: Path, flags: int) -> U8:
    data = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise LayoutError(f"{path} is not a readable image")
    return np.asarray(image, dtype=np.uint8)


# --- export -------------------------------------------------------------------------------------


class ExportReport(BaseModel):
    out: str
    version: str
    pairs: int
    train: int
    test: int


def export_public(
    reader: ShardReader,
    manifest: Manifest,
    out: Path,
    *,
    quality: int = JPEG_QUALITY,
    progress: bool = False,
) -> ExportReport:
    """Write ``manifest``'s samples in the public layout into ``out`` (new or empty)."""
    if out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out} exists and is not empty; export needs a new folder")
    test_rounds = set(manifest.splits.test)
    order = [i for i, r in enumerate(reader.refs) if r.round not in test_rounds]
    n_train = len(order)
    order += [i for i, r in enumerate(reader.refs) if r.round in test_rounds]
    tmp = out.with_name(f".{out.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / RGB_DIR).mkdir(parents=True)
    (tmp / TAC_DIR).mkdir()
    train_rows: list[list[str]] = []
    test_rows: list[list[str]] = []
    for i, index in enumerate(tqdm(order, desc="export", unit="pair", disable=not progress)):
        camera, tactile, record = reader.images(index)
        url = f"{RGB_DIR}/image_{i}_rgb.jpg"
        tac = f"{TAC_DIR}/image_{i}_tac.jpg"
        (tmp / url).write_bytes(stable_jpeg(camera, quality))
        (tmp / tac).write_bytes(stable_jpeg(tactile, quality))
        if i < n_train:
            train_rows.append([url, tac, record.caption])
        else:
            test_rows.append([url, record.caption])
    _write_csv(tmp / TRAIN_CSV, ["url", "tactile", "caption"], train_rows)
    _write_csv(tmp / TEST_CSV, ["url", "caption"], test_rows)
    marker = {
        "format": "ssvtp-public-layout",
        "source_version": manifest.id,
        "camera": f"{CAMERA_PX}x{CAMERA_PX} grayscale, {CAMERA_MM_PER_PX} mm/px, already "
        "cropped (import with camera_crop=1.0)",
        "camera_crop": 1.0,
        "tactile": "320x240 RGB (portrait), 0.05 mm/px, colour order RGB",
        "tactile_order": "rgb",
        "poses": "not exported (the public layout has none)",
    }
    (tmp / MARKER).write_text(json.dumps(marker, indent=2) + "\n")
    if out.exists():
        out.rmdir()
    tmp.rename(out)
    return ExportReport(
        out=str(out), version=manifest.id, pairs=len(order), train=n_train, test=len(test_rows)
    )


def _write_csv(path: Path, header: list[str], rows: list[list[str]]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    path.write_text(buffer.getvalue(), encoding="utf-8")


# --- import -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImportOptions:
    camera_crop: float | None = None  # fraction of the long side; None: 1.0 for our exports
    tactile_order: TactileOrder = "rgb"
    allow_unpaired: bool = False
    pair_by_index: bool = False  # pair images_rgb/images_tac by index when a CSV is missing
    round_size: int = 450  # the original collector's pass: 30 x 15 points
    name: str | None = None  # folder under DATA_DIR/imports (default: from the source)


class ImportReport(BaseModel):
    source: str
    version: str
    created: bool
    imported_to: str
    pairs: int
    train: int
    test: int
    camera_crop: float
    tactile_order: TactileOrder
    tactile_order_note: str
    swapped: list[str]
    skipped: list[str]
    unlisted: list[str]
    poses: str = "none: the public layout carries no poses (records say poses_known=false)"
    paired_by: str


@dataclass
class _Row:
    split: Literal["train", "test"]
    index: int
    url: str  # relative to the source folder, POSIX
    tactile: str
    caption: str


def _relative_file(source: Path, value: str, where: str) -> str:
    value = value.strip().replace("\\", "/")
    path = PurePosixPath(value)
    if not value or path.is_absolute() or ".." in path.parts:
        raise LayoutError(f"{where}: {value!r} is not a path inside the dataset folder")
    return path.as_posix()


def _tactile_for(url: str) -> str | None:
    """``.../images_rgb/image_{i}_rgb.jpg`` -> ``.../images_tac/image_{i}_tac.jpg``: only the
    file name and its folder are rewritten, never "rgb" elsewhere in the path."""
    path = PurePosixPath(url)
    match = _RGB_NAME.match(path.name)
    if match is None:
        return None
    parent = path.parent
    if parent.name == RGB_DIR:
        parent = parent.parent / TAC_DIR
    return (parent / f"image_{match.group(1)}_tac.{match.group(2)}").as_posix()


def _index_of(url: str, fallback: int) -> int:
    match = _RGB_NAME.match(PurePosixPath(url).name)
    return int(match.group(1)) if match else fallback


def _read_csv(path: Path) -> list[dict[str, str]]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as err:
        raise LayoutError(f"{path} is not UTF-8 text: {err}") from err
    reader = csv.DictReader(io.StringIO(text))
    if reader.fieldnames is None or "url" not in reader.fieldnames:
        raise LayoutError(
            f"{path} has no header with a 'url' column (found {reader.fieldnames}); the public "
            "layout's header is url,tactile,caption (train) or url,caption (test)"
        )
    return [dict(row) for row in reader]


def _rows(source: Path, options: ImportOptions) -> tuple[list[_Row], str]:
    train_csv, test_csv = source / TRAIN_CSV, source / TEST_CSV
    if not train_csv.is_file():
        if not options.pair_by_index:
            found = sorted(p.name for p in source.iterdir())[:8]
            raise LayoutError(
                f"no {TRAIN_CSV} in {source} (it holds {found}); the public layout lists pairs "
                f"in {TRAIN_CSV} (url,tactile,caption). To pair {RGB_DIR}/image_{{i}}_rgb.jpg "
                f"with {TAC_DIR}/image_{{i}}_tac.jpg by index instead, pass --pair-by-index"
            )
        return _rows_by_index(source, options), "index (no train.csv)"
    rows: list[_Row] = []
    for k, row in enumerate(_read_csv(train_csv)):
        where = f"{train_csv} row {k + 2}"
        url = _relative_file(source, row.get("url") or "", where)
        tactile_value = row.get("tactile")
        tactile = (
            _relative_file(source, tactile_value, where) if tactile_value else _tactile_for(url)
        )
        if tactile is None:
            raise LayoutError(f"{where}: no tactile column and {url!r} is not image_{{i}}_rgb")
        rows.append(_Row("train", _index_of(url, k), url, tactile, row.get("caption") or ""))
    if test_csv.is_file():
        for k, row in enumerate(_read_csv(test_csv)):
            where = f"{test_csv} row {k + 2}"
            url = _relative_file(source, row.get("url") or "", where)
            tactile_value = row.get("tactile")
            tactile = (
                _relative_file(source, tactile_value, where) if tactile_value else _tactile_for(url)
            )
            if tactile is None:
                raise LayoutError(
                    f"{where}: {url!r} is not named image_{{i}}_rgb.jpg, so its tactile file "
                    "cannot be found (test.csv has no tactile column)"
                )
            rows.append(_Row("test", _index_of(url, k), url, tactile, row.get("caption") or ""))
    return rows, "csv"


def _rows_by_index(source: Path, options: ImportOptions) -> list[_Row]:
    rgb: dict[int, str] = {}
    tac: dict[int, str] = {}
    for folder, pattern, into in ((RGB_DIR, _RGB_NAME, rgb), (TAC_DIR, _TAC_NAME, tac)):
        for path in (source / folder).iterdir():
            match = pattern.match(path.name)
            if match:
                into[int(match.group(1))] = f"{folder}/{path.name}"
    unpaired = sorted(set(rgb) ^ set(tac))
    if unpaired and not options.allow_unpaired:
        names = [rgb.get(i) or tac[i] for i in unpaired[:5]]
        raise LayoutError(
            f"{len(unpaired)} images in {source} have no partner, e.g. {names}; "
            "pass --allow-unpaired to skip them"
        )
    return [_Row("train", i, rgb[i], tac[i], "") for i in sorted(set(rgb) & set(tac))]


def _is_tactile_shape(image: U8) -> bool:
    return image.ndim == 3 and image.shape[:2] == TACTILE_SHAPE[:2]


def _camera_crop(frame: U8, crop: float) -> U8:
    """Centred square of ``crop`` x the long side (clipped to the short side) -> 256 x 256."""
    height, width = frame.shape[:2]
    side = min(round(crop * max(height, width)), height, width)
    top, left = (height - side) // 2, (width - side) // 2
    square = frame[top : top + side, left : left + side]
    if side == CAMERA_PX:
        return np.ascontiguousarray(square)
    interpolation = cv2.INTER_AREA if side > CAMERA_PX else cv2.INTER_LINEAR
    resized = cv2.resize(square, (CAMERA_PX, CAMERA_PX), interpolation=interpolation)
    return np.asarray(resized, dtype=np.uint8)


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-.") or "import"


def _load_pair(source: Path, row: _Row, crop: float, order: TactileOrder) -> tuple[U8, U8, bool]:
    rgb_path, tac_path = source / row.url, source / row.tactile
    first = _decode(rgb_path, cv2.IMREAD_UNCHANGED)
    second = _decode(tac_path, cv2.IMREAD_UNCHANGED)
    swapped = _is_tactile_shape(first) and not _is_tactile_shape(second)
    if swapped:
        first, second = second, first
    if not _is_tactile_shape(second):
        raise LayoutError(
            f"{tac_path if not swapped else rgb_path}: tactile images are 240 wide x 320 high "
            f"RGB, this one is {second.shape}"
        )
    if first.ndim == 3:
        gray = cv2.cvtColor(
            first, cv2.COLOR_BGR2GRAY if first.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        )
        first = np.asarray(gray, dtype=np.uint8)
    camera = _camera_crop(first, crop)
    # OpenCV decodes to BGR: reversing gives the file's RGB. A file that holds BGR data saved
    # as RGB ("bgr") is already in the right order as OpenCV returns it.
    tactile = np.ascontiguousarray(second[..., ::-1] if order == "rgb" else second)
    return camera, tactile, swapped


def import_public(
    source: Path, data_dir: Path, options: ImportOptions | None = None, progress: bool = False
) -> ImportReport:
    options = options or ImportOptions()
    source = source.resolve()
    if not source.is_dir():
        raise LayoutError(f"{source} is not a folder")
    missing_dirs = [d for d in (RGB_DIR, TAC_DIR) if not (source / d).is_dir()]
    if missing_dirs:
        raise LayoutError(
            f"{source} has no {' or '.join(missing_dirs)} folder; the public layout has "
            f"{RGB_DIR}/image_{{i}}_rgb.jpg and {TAC_DIR}/image_{{i}}_tac.jpg"
        )
    marker = _read_marker(source)
    crop = options.camera_crop
    if crop is None:
        value = marker.get("camera_crop", DEFAULT_CAMERA_CROP)
        crop = float(value) if isinstance(value, int | float) else DEFAULT_CAMERA_CROP
    if not 0.0 < crop <= 1.0:
        raise LayoutError(f"camera crop must be in (0, 1], got {crop}")
    rows, paired_by = _rows(source, options)
    listed = {r.url for r in rows} | {r.tactile for r in rows}
    missing = [p for r in rows for p in (r.url, r.tactile) if not (source / p).is_file()]
    skipped: list[str] = []
    if missing:
        if not options.allow_unpaired:
            raise LayoutError(
                f"{len(missing)} files listed in {source.name}'s CSVs are missing, e.g. "
                f"{missing[:5]}; pass --allow-unpaired to skip those pairs"
            )
        gone = set(missing)
        skipped = [f"{r.url} + {r.tactile}" for r in rows if r.url in gone or r.tactile in gone]
        rows = [r for r in rows if r.url not in gone and r.tactile not in gone]
    if not rows:
        raise LayoutError(f"no pairs to import in {source}")
    unlisted = sorted(
        f"{d}/{p.name}"
        for d in (RGB_DIR, TAC_DIR)
        for p in (source / d).iterdir()
        if f"{d}/{p.name}" not in listed
    )
    seen: set[int] = set()
    for row in rows:
        if row.index in seen:
            raise LayoutError(f"{source}: image index {row.index} is listed twice ({row.url})")
        seen.add(row.index)

    digest = hashlib.sha256()
    for name in (TRAIN_CSV, TEST_CSV):
        if (source / name).is_file():
            digest.update((source / name).read_bytes())
    for row in rows:
        for rel in (row.url, row.tactile):
            digest.update(f"{rel}:{(source / rel).stat().st_size};".encode())
    digest.update(f"crop={crop};order={options.tactile_order};size={options.round_size}".encode())
    name = _slug(options.name or source.name) + "-" + digest.hexdigest()[:8]
    target = data_dir / IMPORTS_DIR / name

    train = [r for r in rows if r.split == "train"]
    test = [r for r in rows if r.split == "test"]
    size = max(1, options.round_size)
    rounds: list[tuple[int, list[_Row]]] = []
    for start in range(0, len(train), size):
        rounds.append((len(rounds), train[start : start + size]))
    test_rounds: list[int] = []
    for start in range(0, len(test), size):
        test_rounds.append(len(rounds))
        rounds.append((len(rounds), test[start : start + size]))

    swapped: list[str] = []
    if not target.is_dir():
        tmp = target.with_name(f".{name}.partial")
        shutil.rmtree(tmp, ignore_errors=True)
        bar = tqdm(total=len(rows), desc="import", unit="pair", disable=not progress)
        for round_index, members in rounds:
            for part, start in enumerate(range(0, len(members), SAMPLES_PER_SHARD)):
                chunk = members[start : start + SAMPLES_PER_SHARD]
                pairs = list(_pairs(source, chunk, round_index, crop, options, swapped, name))
                write_shard(
                    tmp / f"{shard_name(round_index, part)}.mcap",
                    _rig(),
                    _round(round_index, source, chunk),
                    pairs,
                )
                bar.update(len(chunk))
        bar.close()
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp.rename(target)
    else:
        # already imported with the same content and options: the shards are reused as they are
        for row in rows:
            first = _decode(source / row.url, cv2.IMREAD_UNCHANGED)
            second = _decode(source / row.tactile, cv2.IMREAD_UNCHANGED)
            if _is_tactile_shape(first) and not _is_tactile_shape(second):
                swapped.append(f"{row.url} <-> {row.tactile}")
    manifest, created = create_version(
        data_dir,
        sorted(target.glob("*.mcap")),
        test_rounds=test_rounds,
        description=f"imported from {source}",
    )
    return ImportReport(
        source=str(source),
        version=manifest.id,
        created=created,
        imported_to=str(target),
        pairs=len(rows),
        train=len(train),
        test=len(test),
        camera_crop=crop,
        tactile_order=options.tactile_order,
        tactile_order_note=(
            "tactile files assumed to be ordinary RGB JPEGs; if red and blue look swapped, "
            "import again with --tactile-order bgr"
            if options.tactile_order == "rgb"
            else "tactile files assumed to hold BGR data saved as RGB (red and blue swapped back)"
        ),
        swapped=swapped,
        skipped=skipped,
        unlisted=unlisted,
        paired_by=paired_by,
    )


def _read_marker(source: Path) -> dict[str, object]:
    path = source / MARKER
    if not path.is_file():
        return {}
    try:
        value = json.loads(path.read_text())
    except ValueError as err:
        raise LayoutError(f"{path} is not valid JSON: {err}") from err
    return value if isinstance(value, dict) else {}


def _pairs(
    source: Path,
    rows: Sequence[_Row],
    round_index: int,
    crop: float,
    options: ImportOptions,
    swapped: list[str],
    name: str,
) -> Iterator[tuple[SampleRecord, U8, U8]]:
    zero = Pose(x=0.0, y=0.0, z=0.0, yaw=0.0)
    for seq, row in enumerate(rows):
        camera, tactile, was_swapped = _load_pair(source, row, crop, options.tactile_order)
        if was_swapped:
            swapped.append(f"{row.url} <-> {row.tactile}")
        record = SampleRecord(
            sample_id=f"{name}-{row.index}",
            round=round_index,
            shard_sequence=seq,
            grid_index=row.index,
            grid_row=0,
            grid_col=0,
            surface=f"imported: {source.name} ({row.split})",
            planned=zero,
            jitter_xy_m=(0.0, 0.0),
            jitter_yaw_rad=0.0,
            camera_pose=zero,
            tactile_pose=zero,
            contact_force_n=0.0,
            camera_timestamp_ns=0,
            tactile_timestamp_ns=0,
            camera_mm_per_px=CAMERA_MM_PER_PX,
            tactile_mm_per_px=TACTILE_MM_PER_PX,
            camera_serial="unknown",
            tactile_serial="unknown",
            quality=QualityFlags(force_ok=False, aligned=None, fresh_frames=True, attempts=1),
            source="imported",
            poses_known=False,
            caption=row.caption,
            origin=f"{row.url} + {row.tactile}",
        )
        yield record, camera, tactile


def _rig() -> RigMetadata:
    return RigMetadata(
        software_version="ssvtp-dataset-import",
        rig="imported/public-layout",
        clock="unix",
        mount_offset_m=(0.0, 0.0, 0.0),
        stamp_force_n=0.0,
        grid_spacing_m=0.0,
        grid_jitter_m=0.0,
        grid_yaw_max_rad=0.0,
        tactile_shape=TACTILE_SHAPE,
        camera_shape=(CAMERA_PX, CAMERA_PX),
    )


def _round(round_index: int, source: Path, rows: Sequence[_Row]) -> RoundMetadata:
    return RoundMetadata(
        round=round_index,
        seed=0,
        surface=f"imported: {source.name} ({rows[0].split if rows else 'train'})",
        grid_points=len(rows),
        started_unix=0.0,
        region=(0.0, 0.0, 0.0, 0.0),
    )

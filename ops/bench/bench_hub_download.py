"""``ssvtp dataset download hf://... --subset ssvtp`` against the way users fetch it today:
every part downloaded, joined with ``zip -s0``, the whole archive unzipped. Both against the
same ``zip -s`` archive (ZIP64 records forced) served by the Hub stand-in of the tests on
loopback, in one run.

The archive mimics the TVL release's shape: ``tvl_dataset/ssvtp/`` (the public layout, webcam
frames with sensor-like noise so the JPEGs are frame-sized) beside a larger ``tvl_dataset/hct/``
of one big member and many small ones (so the central directory has the weight of many files).

    .venv/bin/python ops/bench/bench_hub_download.py --pairs 300 --unrelated-mb 400

Printed: bytes fetched against the compressed size of the ssvtp members (target <= 1.1x) and
against the whole archive; wall time of fetch + extract against download + unpack of the
whole archive, and with the (common) import added to both; ``--rate-mb-s`` serves each
connection at most that fast, as a real link would. Also what ``zip -s0`` + ``unzip -t`` (the
route users are told to take) say of the same parts.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the tests' Hub stand-in
from machine import describe

from dataset.hub import download_subset
from dataset.public_layout import ImportOptions, import_public
from dataset.split_zip import LocalPart, open_split_zip, read_end_record
from tests.hub_stand_in import HubState, split_archive, start_hub

REPO_ID = "mlfu7/Touch-Vision-Language-Dataset"


def whole_archive(endpoint: str, parts: list[Path], work: Path) -> tuple[float, int, Path]:
    """Today's route: GET every part, then unpack the whole archive. Unpacked by zipfile over
    the local parts (:mod:`dataset.split_zip`): ``zip -s0`` + ``unzip``, the route users are
    told to take, breaks members that span three parts or more (see :func:`joined_by_zip`)."""
    started = time.perf_counter()
    fetched = 0
    download = work / "download"
    download.mkdir(parents=True)
    with httpx.Client(follow_redirects=True, timeout=60) as client:
        for part in parts:
            url = f"{endpoint}/datasets/{REPO_ID}/resolve/main/{part.name}"
            with client.stream("GET", url) as response, (download / part.name).open("wb") as out:
                response.raise_for_status()
                for piece in response.iter_raw():
                    out.write(piece)
                    fetched += len(piece)
    local = [LocalPart(download / p.name) for p in parts]
    with open_split_zip(local, read_end_record(local[-1])) as archive:
        archive.extractall(work / "unpacked")  # every member, each CRC-checked
    return time.perf_counter() - started, fetched, work / "unpacked" / "tvl_dataset" / "ssvtp"


def joined_by_zip(parts: list[Path], work: Path) -> str:
    """What ``zip -s0`` (join) then ``unzip -t`` (test) say of the parts."""
    work.mkdir(parents=True, exist_ok=True)
    joined = work / "joined.zip"
    subprocess.run(
        ["zip", "-q", "-s0", str(parts[-1]), "--out", str(joined)],
        stderr=subprocess.DEVNULL,
        check=False,
    )
    test = subprocess.run(["unzip", "-tq", str(joined)], capture_output=True, text=True)
    lines = (test.stdout + test.stderr).strip().splitlines()
    return f"exit {test.returncode}: {lines[0] if lines else ''}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=300)
    parser.add_argument("--unrelated-mb", type=int, default=400)
    parser.add_argument("--unrelated-files", type=int, default=20000)
    parser.add_argument("--split", default="64m", help="zip -s part size")
    parser.add_argument(
        "--rate-mb-s", type=float, help="serve at most this many MB/s a connection (a real link)"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if shutil.which("zip") is None or shutil.which("unzip") is None:
        print("needs Info-ZIP's zip and unzip (apt-get install -y zip unzip)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        made = time.perf_counter()
        parts = split_archive(
            root,
            pairs=args.pairs,
            test_pairs=max(1, args.pairs // 10),
            unrelated_bytes=args.unrelated_mb * 1024 * 1024,
            unrelated_files=args.unrelated_files,
            split=args.split,
            frame_size=(1280, 720),
        )
        made = time.perf_counter() - made
        state = HubState()
        state.add_repo(REPO_ID, parts)
        state.rate_bytes_per_s = args.rate_mb_s * 1e6 if args.rate_mb_s else None
        hub = start_hub(state)
        try:
            started = time.perf_counter()
            report = download_subset(
                f"hf://datasets/{REPO_ID}",
                root / "ours-data",
                endpoint=hub.endpoint,
                cache=root / "ours-cache",
                token=False,
            )
            ours_total = time.perf_counter() - started
            base_s, base_bytes, base_folder = whole_archive(hub.endpoint, parts, root / "base")
        finally:
            hub.stop()
        zip_join = joined_by_zip(parts, root / "join")
        imported = time.perf_counter()  # the import both routes end with, timed on its own
        import_public(base_folder, root / "base-data", ImportOptions(name="baseline"))
        import_s = time.perf_counter() - imported
    ours_fetch = ours_total - import_s
    results = {
        "machine": describe(),
        "pairs": args.pairs,
        "rate_mb_s_per_connection": args.rate_mb_s or "loopback, unlimited",
        "archive_bytes": report.archive_bytes,
        "parts": len(report.parts),
        "subset_files": report.members,
        "subset_compressed_bytes": report.compressed_bytes,
        "ours_fetched_bytes": report.fetched_bytes,
        "bytes_ratio_to_subset": round(report.fetched_bytes / report.compressed_bytes, 4),
        "baseline_fetched_bytes": base_bytes,
        "bytes_ratio_to_whole_archive": round(report.fetched_bytes / base_bytes, 4),
        "ours_fetch_extract_s": round(ours_fetch, 2),
        "baseline_download_unpack_s": round(base_s, 2),
        "time_ratio": round(ours_fetch / base_s, 3),
        "import_s": round(import_s, 2),
        "time_ratio_with_import": round(ours_total / (base_s + import_s), 3),
        "archive_made_s": round(made, 1),
        "zip_s0_then_unzip_t": zip_join,
    }
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for key, value in results.items():
            print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

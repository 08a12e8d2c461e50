"""``ssvtp checkpoints list|fetch|show``: what a registry holds; a verified local copy of a version;
what a version does on its held-out data (figures and the quality report).

``--registry`` is a registry directory or the URL of a server (``ssvtp collect``/``serve``, e.g.
``http://127.0.0.1:8765``). ``fetch`` verifies every file's size and sha256 against the manifest
and exits non-zero with the reason on any mismatch; verified copies are cached.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "checkpoints", help="list, fetch and show published checkpoint versions"
    )
    sub = parser.add_subparsers(dest="checkpoints_command", metavar="CHECKPOINTS_COMMAND")
    sub.required = True

    listing = sub.add_parser("list", help="versions in a registry, newest last")
    listing.add_argument("--registry", required=True, help="registry directory or http(s) URL")
    listing.add_argument("--json", action="store_true", help="print the listing as JSON")
    listing.set_defaults(handler=_list)

    fetch = sub.add_parser("fetch", help="download and verify one version into the cache")
    fetch.add_argument("version", help="vNNNN or 'latest'")
    fetch.add_argument("--registry", required=True, help="registry directory or http(s) URL")
    fetch.add_argument(
        "--cache", type=Path, help="cache directory (default: ~/.cache/ssvtp/checkpoints)"
    )
    fetch.add_argument("--json", action="store_true", help="print the result as JSON")
    fetch.set_defaults(handler=_fetch)

    show = sub.add_parser(
        "show",
        help="retrieval, embedding-map and rotation figures and the quality report of a version "
        "on its dataset's held-out rounds",
    )
    show.add_argument("version", help="vNNNN or 'latest'")
    show.add_argument("--data", type=Path, default=Path("data"), help="data directory")
    show.add_argument(
        "--registry", help="registry directory or http(s) URL (default: DATA/checkpoints)"
    )
    show.add_argument("--out", type=Path, default=Path("show"), help="folder for the figures")
    show.add_argument("--seed", type=int, default=0, help="the draws' seed (as validation's)")
    show.add_argument("--json", action="store_true", help="print the quality report as JSON")
    show.set_defaults(handler=_show)


def _registry(value: str) -> str | Path:
    return value if value.startswith(("http://", "https://")) else Path(value)


def _list(args: argparse.Namespace) -> int:
    from training.registry import list_versions

    listing = list_versions(_registry(args.registry))
    if args.json:
        print(listing.model_dump_json(indent=2))
        return 0
    if not listing.versions:
        print(f"no versions in {args.registry}")
        return 0
    for summary in listing.versions:
        mark = " (latest)" if summary.version == listing.latest else ""
        metrics = ", ".join(
            f"{k} {v:.3f}" for k, v in sorted(summary.metrics.items()) if "top" in k
        )
        print(
            f"{summary.version}{mark}  {summary.created}  {summary.backbone}  "
            f"parent {summary.parent_version or '-'}  data {summary.dataset_version or '-'}  "
            f"{summary.bytes / 1e6:.1f} MB  {metrics}"
        )
    return 0


def _fetch(args: argparse.Namespace) -> int:
    from training.registry import fetch

    fetched = fetch(_registry(args.registry), args.version, args.cache)
    if args.json:
        print(
            json.dumps(
                {
                    "version": fetched.manifest.version,
                    "path": str(fetched.path),
                    "from_cache": fetched.from_cache,
                    "files": {k: v.model_dump() for k, v in fetched.manifest.files.items()},
                },
                indent=2,
            )
        )
    else:
        how = "already cached, verified" if fetched.from_cache else "fetched and verified"
        files = len(fetched.manifest.files)
        print(f"{fetched.manifest.version}: {how} ({files} files) in {fetched.path}")
    return 0


def _show(args: argparse.Namespace) -> int:
    from tasks.quality_figures import show_checkpoint
    from training.loader import load_checkpoint

    registry = _registry(args.registry) if args.registry else args.data / "checkpoints"
    checkpoint = load_checkpoint(registry, args.version)
    result = show_checkpoint(checkpoint, args.data, args.out, args.seed)
    if args.json:
        print(json.dumps(result["quality"], indent=2))
        return 0
    quality: Any = result["quality"]
    overall, felt = quality["retrieval"]["all"], quality["retrieval"].get("felt")
    print(f"{checkpoint.manifest.version} on {quality['pairs']} held-out pairs:")
    for name, row in (("all", overall), ("felt features", felt)):
        if row is None:
            continue
        ceiling = f", ceiling {row['ceiling_top5']:.1%}" if "ceiling_top5" in row else ""
        print(
            f"  {name}: top-1 v2t/t2v {row['v2t_top1']:.1%} / {row['t2v_top1']:.1%}, "
            f"top-5 {row['v2t_top5']:.1%} / {row['t2v_top5']:.1%}{ceiling}"
        )
    rotation = quality.get("rotation")
    if rotation is not None:
        # a network trained modulo 180 degrees has the half-turn figures only
        suffix = "" if "rotation_within1" in rotation else "_mod180"
        overall, oriented = (
            rotation[f"rotation_within1{suffix}"],
            rotation.get(f"oriented_within1{suffix}"),
        )
        what = "rotation within one bin" + (" modulo 180 degrees" if suffix else "")
        line = f"  {what}: {overall:.1%} overall"
        if oriented is not None:
            line += f", {oriented:.1%} on oriented pairs"
        print(line)
    figures: Any = result["figures"]
    print("  wrote " + ", ".join(figures.values()) + f", {result['report']}")
    return 0

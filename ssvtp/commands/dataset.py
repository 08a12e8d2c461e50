"""``ssvtp dataset ...``: create, list, verify, stats, export, import, release, download."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from schemas.errors import SsvtpError


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "dataset", help="dataset versions: verify, stats, export, import, release, download"
    )
    sub = parser.add_subparsers(dest="dataset_command", metavar="DATASET_COMMAND", required=True)

    def add(name: str, help_text: str, handler: Any, version: bool = False) -> Any:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--data", type=Path, default=Path("data"), help="data directory")
        p.add_argument("--json", action="store_true", help="print the result as JSON")
        p.add_argument("--no-progress", action="store_true", help="no progress bars")
        if version:
            p.add_argument("version", nargs="?", default="latest", help="id, prefix or 'latest'")
        p.set_defaults(handler=handler)
        return p

    create = add(
        "create",
        "freeze the finished shards of DATA/shards (or of every rig under an s3:// prefix) "
        "into a version",
        _create,
    )
    create.add_argument(
        "source",
        nargs="?",
        help="s3://bucket/prefix: every rig's shards stored there (copied into DATA/s3/; the "
        "s3 extra); default DATA/shards",
    )
    create.add_argument("--test-rounds", help="held-out rounds, e.g. 3,7 (default: by hash)")
    create.add_argument("--test-fraction", type=float, default=0.1)
    create.add_argument("--seed", type=int, default=0, help="seed of the round hash")
    create.add_argument("--description", default="")

    add("list", "list the versions in DATA", _list)

    verify = add(
        "verify",
        "check sha256, readability (CRCs), sample counts and alignment of a version "
        "(--all: every shard in DATA/shards, no manifest)",
        _verify,
        version=True,
    )
    verify.add_argument("--all", action="store_true", help="every shard file, not a version")

    add("stats", "a version's statistics (counts, per-channel mean/std, forces)", _stats, True)

    export = add("export", "write a version in the public SSVTP/TVL layout", _export, True)
    export.add_argument("--format", choices=["ssvtp"], default="ssvtp")
    export.add_argument("--out", type=Path, required=True, help="new folder to write")
    export.add_argument("--quality", type=int, default=95, help="JPEG quality")

    imp = add("import", "import a folder in the public SSVTP/TVL layout as a version", _import)
    imp.add_argument("source", type=Path, help="folder with images_rgb/, images_tac/, train.csv")
    _import_arguments(imp)

    release = add("release", "freeze a version into tar parts + SHA256SUMS + card", _release, True)
    release.add_argument("--out", type=Path, help="new folder (default DATA/releases/<id>)")
    release.add_argument("--license", default="unspecified", help="licence named in the card")
    release.add_argument("--part-gb", type=float, default=2.0, help="size bound of one part")

    download = add(
        "download",
        "download a version into DATA (resumes, verifies); or, from a Hub dataset "
        "(hf://datasets/OWNER/NAME), only the --subset folder of its split zip, imported",
        _download,
    )
    download.add_argument(
        "url", help="http://host:port[/api/v1/datasets/<id>|latest] or hf://datasets/OWNER/NAME"
    )
    download.add_argument("--retries", type=int, default=3)
    hub = download.add_argument_group("from the Hugging Face Hub (hf:// URLs)")
    hub.add_argument("--subset", default="ssvtp", help="folder of the archive to fetch (ssvtp)")
    hub.add_argument("--revision", help="branch, tag or commit (default main)")
    hub.add_argument(
        "--archive",
        default=None,
        help="the archive's last part, whose end records list the rest (default "
        "tvl_dataset_sharded.zip)",
    )
    hub.add_argument(
        "--parts",
        help="all the parts in order, comma-separated, when they are not named as zip -s "
        "names them (NAME.z01,NAME.z02,...,NAME.zip)",
    )
    hub.add_argument(
        "--cache",
        type=Path,
        help="where the parts and the extracted folder go (default: the Hub's assets cache, "
        "HF_HOME/assets/ssvtp)",
    )
    _import_arguments(download)


def _import_arguments(parser: Any) -> None:
    """How a public-layout folder is read: shared by ``import`` and a Hub ``download``."""
    parser.add_argument(
        "--camera-crop",
        type=float,
        help="camera crop as a fraction of the frame's long side (default 0.30, twice the "
        "original code's 0.15 tactile-sized crop; 1.0 for our own exports)",
    )
    parser.add_argument(
        "--tactile-order",
        choices=["rgb", "bgr"],
        default="rgb",
        help="rgb: ordinary RGB JPEGs (assumed); bgr: red and blue were swapped when saved",
    )
    parser.add_argument("--allow-unpaired", action="store_true", help="skip (and report) them")
    parser.add_argument("--pair-by-index", action="store_true", help="no train.csv: pair by index")
    parser.add_argument("--round-size", type=int, default=450, help="pairs per imported round")
    parser.add_argument("--name", help="folder name under DATA/imports")


def _import_options(args: argparse.Namespace) -> Any:
    from dataset.public_layout import ImportOptions

    return ImportOptions(
        camera_crop=args.camera_crop,
        tactile_order=args.tactile_order,
        allow_unpaired=args.allow_unpaired,
        pair_by_index=args.pair_by_index,
        round_size=args.round_size,
        name=args.name,
    )


def _progress(args: argparse.Namespace) -> bool:
    return not args.no_progress and not args.json and sys.stderr.isatty()


def _emit(args: argparse.Namespace, result: Any, text: str) -> None:
    if args.json:
        payload = result.model_dump(mode="json") if hasattr(result, "model_dump") else result
        print(json.dumps(payload, indent=2))
    else:
        print(text)


def _create(args: argparse.Namespace) -> int:
    from dataset.versions import create_version

    test_rounds = None
    if args.test_rounds:
        try:
            test_rounds = [int(r) for r in args.test_rounds.split(",") if r.strip()]
        except ValueError:
            raise SsvtpError(
                f"--test-rounds takes integers like 3,7, got {args.test_rounds!r}"
            ) from None
    options: dict[str, Any] = {
        "test_rounds": test_rounds,
        "test_fraction": args.test_fraction,
        "seed": args.seed,
        "description": args.description,
        "progress": _progress(args),
    }
    try:
        if args.source is not None:
            from dataset.s3 import create_s3_version
            from schemas.object_store import is_s3_url

            if not is_s3_url(args.source):
                raise SsvtpError(f"a source to create from is an s3:// URL, got {args.source!r}")
            manifest, created = create_s3_version(args.source, args.data, **options)
        else:
            manifest, created = create_version(args.data, **options)
    except ValueError as err:
        raise SsvtpError(str(err)) from err
    state = "created" if created else "unchanged, already"
    _emit(
        args,
        {"id": manifest.id, "created": created, "samples": manifest.samples},
        f"dataset {manifest.id}: {state} ({manifest.samples} pairs, {len(manifest.shards)} "
        f"shards, test rounds {manifest.splits.test})",
    )
    return 0


def _list(args: argparse.Namespace) -> int:
    from dataset.versions import DatasetStore

    manifests = DatasetStore(args.data).manifests()
    rows = [
        {
            "id": m.id,
            "created_unix": m.created_unix,
            "samples": m.samples,
            "shards": len(m.shards),
            "source": m.source,
            "description": m.description,
        }
        for m in manifests
    ]
    text = "\n".join(
        f"{r['id']}  {r['samples']:6d} pairs  {r['shards']:4d} shards  {r['source']}  "
        f"{r['description']}"
        for r in rows
    )
    _emit(args, rows, text or f"no dataset versions in {args.data}")
    return 0


def _verify(args: argparse.Namespace) -> int:
    from dataset.errors import IntegrityError
    from dataset.reader import data_dir_shards
    from dataset.versions import DatasetStore, verify_paths, verify_version

    def show(check: Any) -> None:
        if not args.json:
            print(f"{'ok  ' if check.ok else 'FAIL'} {check.path} ({check.samples} pairs)")

    if args.all:
        report = verify_paths(data_dir_shards(args.data), on_shard=show)
    else:
        store = DatasetStore(args.data)
        report = verify_version(store, store.resolve(args.version), on_shard=show)
    if args.json:
        print(json.dumps(report.model_dump(mode="json"), indent=2))
    if not report.ok:
        problems = report.problems
        raise IntegrityError(
            f"verify failed: {len(problems)} problems in "
            f"{sum(not s.ok for s in report.shards)} shards; first: {problems[0]}"
        )
    if not args.json:
        print(f"verified {report.samples} pairs in {len(report.shards)} shards")
    return 0


def _stats(args: argparse.Namespace) -> int:
    from dataset.versions import DatasetStore

    manifest = DatasetStore(args.data).resolve(args.version)
    s = manifest.statistics
    lines = [
        f"dataset {manifest.id}: {s.samples} pairs ({s.train_samples} train, "
        f"{s.test_samples} test), {len(s.rounds)} rounds, {len(s.surfaces)} surfaces",
    ]
    if s.camera and s.tactile:
        lines.append(f"camera mean {s.camera.mean} std {s.camera.std}")
        lines.append(f"tactile mean {s.tactile.mean} std {s.tactile.std}")
    if s.force_n:
        f = s.force_n
        lines.append(f"force N: mean {f.mean} std {f.std} p05 {f.p05} p50 {f.p50} p95 {f.p95}")
    if s.imported_samples:
        lines.append(f"{s.imported_samples} imported pairs have no poses or forces")
    _emit(args, s, "\n".join(lines))
    return 0


def _export(args: argparse.Namespace) -> int:
    from dataset.public_layout import export_public
    from dataset.versions import DatasetStore

    store = DatasetStore(args.data)
    manifest = store.resolve(args.version)
    report = export_public(
        store.reader(manifest), manifest, args.out, quality=args.quality, progress=_progress(args)
    )
    _emit(
        args,
        report,
        f"exported {report.pairs} pairs ({report.train} train, {report.test} test) of "
        f"{report.version} to {report.out}",
    )
    return 0


def _import(args: argparse.Namespace) -> int:
    from dataset.public_layout import import_public

    report = import_public(args.source, args.data, _import_options(args), progress=_progress(args))
    _emit(args, report, _import_summary(report))
    return 0


def _import_summary(report: Any) -> str:
    lines = [
        f"imported {report.pairs} pairs ({report.train} train, {report.test} test) from "
        f"{report.source} as dataset {report.version} (paired by {report.paired_by})",
        f"camera crop {report.camera_crop} of the long side; {report.tactile_order_note}",
        f"poses: {report.poses}",
    ]
    if report.swapped:
        lines.append(
            f"SWAPPED: {len(report.swapped)} pairs had images_rgb and images_tac swapped and "
            f"were swapped back, e.g. {report.swapped[0]}"
        )
    if report.skipped:
        lines.append(f"skipped {len(report.skipped)} incomplete pairs, e.g. {report.skipped[0]}")
    if report.unlisted:
        lines.append(f"{len(report.unlisted)} files not in the CSVs, e.g. {report.unlisted[0]}")
    return "\n".join(lines)


def _release(args: argparse.Namespace) -> int:
    from dataset.archive import release
    from dataset.versions import DatasetStore

    store = DatasetStore(args.data)
    manifest = store.resolve(args.version)
    out = args.out or args.data / "releases" / manifest.id
    report = release(
        store,
        manifest,
        out,
        license_name=args.license,
        part_bytes=int(args.part_gb * 1024**3),
        progress=_progress(args),
    )
    _emit(args, report, f"released {manifest.id}: {len(report.parts)} parts in {report.out}")
    return 0


def _download(args: argparse.Namespace) -> int:
    if args.url.startswith("hf://"):
        return _download_hub(args)
    from dataset.download import download_version

    report = download_version(args.url, args.data, progress=_progress(args), retries=args.retries)
    resumed = sum(1 for s in report.shards if s.resumed_from and not s.skipped)
    _emit(
        args,
        report,
        f"dataset {report.version}: {report.samples} pairs, {report.bytes} bytes verified in "
        f"{args.data} ({report.fetched_bytes} fetched, {resumed} shards resumed)",
    )
    return 0


def _download_hub(args: argparse.Namespace) -> int:
    from dataset.hub import DEFAULT_ARCHIVE, download_subset

    parts = [p.strip() for p in args.parts.split(",") if p.strip()] if args.parts else None
    archive = args.archive or (parts[-1] if parts else None)
    if parts and archive != parts[-1]:
        raise SsvtpError(f"--archive {archive} must be the last of --parts ({parts[-1]})")
    report = download_subset(
        args.url,
        args.data,
        subset=args.subset,
        revision=args.revision,
        archive=archive,
        parts=parts,
        cache=args.cache,
        import_options=_import_options(args),
        retries=args.retries,
        progress=_progress(args),
    )
    ratio = report.fetched_bytes / report.compressed_bytes if report.compressed_bytes else 0.0
    fetched = (
        f"{report.fetched_bytes} bytes fetched ({ratio:.3f}x the members' compressed size)"
        if report.fetched_bytes
        else "nothing fetched (already in the cache)"
    )
    lines = [
        f"{report.repo_id}@{(report.commit or report.revision)[:12]}: {report.members} files of "
        f"{report.subset} in {report.archive or DEFAULT_ARCHIVE} ({len(report.parts)} parts, "
        f"{report.archive_bytes} bytes in all); {fetched}, {report.resumed_bytes} resumed from "
        f"{report.cache}",
        _import_summary(report.imported),
    ]
    _emit(args, report, "\n".join(lines))
    return 0

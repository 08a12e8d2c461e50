"""Server memory and file descriptors under slow readers of the streamed archive, ours against
the streaming this project had before (measured in the same run).

    .venv/bin/python ops/bench/bench_slow_readers.py --clients 200 --seconds 60

A version of ``--pairs`` pairs in one shard is served by a fresh server process per case. Each
of ``--clients`` clients requests ``archive.tar`` and then reads 1 KB per second. The server's
resident memory is sampled every second; after ``--seconds`` the clients disconnect, and five
seconds later the server's open descriptors on the data directory are counted.
Baseline: Starlette's ``StreamingResponse`` over a generator that keeps the shard open and
reads 4 MiB at a time, with no bound on concurrent downloads (the code before this bench).
Ours: the dataset router's archive route (at most 32 downloads at once, 503 beyond, 1 MiB per
read, each read opening and closing its file, stopped on disconnect).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from machine import describe
from sim_dataset import collect_dataset

SERVER = textwrap.dedent(
    """
    import sys
    from pathlib import Path

    import uvicorn
    from fastapi.responses import StreamingResponse

    from api.app import create_app
    from api.datasets import dataset_router
    from dataset.archive import plan_archive
    from dataset.versions import DatasetStore

    data_dir, port = Path(sys.argv[1]), int(sys.argv[2])
    app = create_app(token="bench-token-0123456789", extra_routers=[dataset_router(data_dir)])
    store = DatasetStore(data_dir)

    def before(plan):  # the archive stream as it was: the file held open, 4 MiB per read
        for segment in plan.segments:
            if segment.data is not None:
                yield segment.data
                continue
            with segment.path.open("rb") as f:
                while piece := f.read(4 * 1024 * 1024):
                    yield piece

    @app.get("/baseline/archive.tar")
    def baseline():
        return StreamingResponse(before(plan_archive(store, store.latest())))

    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning")
    """
)


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return 0.0


def fds_under(pid: int, folder: Path) -> int:
    count = 0
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            count += os.readlink(f"/proc/{pid}/fd/{fd}").startswith(str(folder))
        except OSError:
            continue
    return count


async def slow_client(port: int, path: str, seconds: float, refused: list[int]) -> None:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())
    await writer.drain()
    first = await reader.read(1024)
    if b" 503 " in first.split(b"\r\n", 1)[0]:
        refused.append(1)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not reader.at_eof():
        await asyncio.sleep(1.0)
        await reader.read(1024)
    writer.close()


async def run_clients(
    port: int, path: str, clients: int, seconds: float, pid: int
) -> dict[str, float]:
    refused: list[int] = []
    peak = 0.0

    async def sample() -> None:
        nonlocal peak
        while True:
            peak = max(peak, rss_mb(pid))
            await asyncio.sleep(1.0)

    sampler = asyncio.create_task(sample())
    await asyncio.gather(*(slow_client(port, path, seconds, refused) for _ in range(clients)))
    sampler.cancel()
    return {"peak_rss_mb": round(peak, 1), "refused_503": len(refused)}


def measure(
    case: str, data_dir: Path, manifest_id: str, clients: int, seconds: float, port: int
) -> dict[str, float]:
    server = subprocess.Popen(
        [sys.executable, "-c", SERVER, str(data_dir), str(port)],
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        time.sleep(8.0)  # imports and start-up
        idle = rss_mb(server.pid)
        path = (
            "/baseline/archive.tar"
            if case == "baseline"
            else f"/api/v1/datasets/{manifest_id}/archive.tar"
        )
        result = asyncio.run(run_clients(port, path, clients, seconds, server.pid))
        time.sleep(5.0)
        result.update(
            idle_rss_mb=round(idle, 1),
            growth_mb=round(result["peak_rss_mb"] - idle, 1),
            rss_after_mb=round(rss_mb(server.pid), 1),
            fds_held_after_disconnect=fds_under(server.pid, data_dir),
        )
        return result
    finally:
        server.terminate()
        server.wait(20)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=100)
    parser.add_argument("--clients", type=int, default=200)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    at_start = describe()
    with tempfile.TemporaryDirectory() as tmp:
        data_dir = collect_dataset(
            Path(tmp), args.pairs, (0.0, 0.5, 0.0, 0.5), samples_per_shard=args.pairs
        )
        from dataset.versions import DatasetStore

        manifest_id = DatasetStore(data_dir).latest().id
        results: dict[str, dict[str, float | str]] = {
            case: dict(measure(case, data_dir, manifest_id, args.clients, args.seconds, port))
            for case, port in (("baseline", 18590), ("ours", 18591))
        }
    growth = float(results["ours"]["growth_mb"]) / max(
        float(results["baseline"]["growth_mb"]), 1e-9
    )
    results["ratio_of_growth"] = {"ours_over_baseline": round(growth, 3)}
    results["machine"] = {"at_start": at_start, "at_end": describe()}
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for key, value in results.items():
            print(key, value)
    return 0


if __name__ == "__main__":
    sys.exit(main())

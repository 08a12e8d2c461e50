"""Download throughput of one large shard and of the streamed archive, ours against nginx
(Debian's package, sendfile on) serving the same files on loopback, measured in the same run,
with 1 and with 16 concurrent clients (curl, body to /dev/null).

    .venv/bin/python ops/bench/bench_download.py --pairs 200

Ours: ``ssvtp serve`` (uvicorn, one process) on the collected data directory: the shard through
``/api/v1/datasets/<id>/files/...`` (ETag, Range-capable), the archive through ``.../archive.tar``
generated on the fly from the shards. nginx serves the shard file and a tar written from the same
archive plan (byte-identical). The best of ``--repeats`` runs is kept for each, interleaved.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sim_dataset import collect_dataset

from dataset.archive import plan_archive
from dataset.versions import DatasetStore

NGINX_CONF = """worker_processes 2;
daemon off;
pid {root}/nginx.pid;
error_log {root}/nginx_error.log;
events {{ worker_connections 1024; }}
http {{
  access_log off;
  sendfile on;
  tcp_nopush on;
  client_body_temp_path {root}/nb; proxy_temp_path {root}/np; fastcgi_temp_path {root}/nf;
  uwsgi_temp_path {root}/nu; scgi_temp_path {root}/ns;
  server {{ listen 127.0.0.1:{port}; root {www}; }}
}}
"""


def fetch(urls: list[str]) -> tuple[float, int]:
    """Run one curl per URL at once; (wall seconds, total bytes)."""
    start = time.perf_counter()
    procs = [
        subprocess.Popen(
            ["curl", "-s", "-f", "-o", "/dev/null", "-w", "%{size_download}", url],
            stdout=subprocess.PIPE,
            text=True,
        )
        for url in urls
    ]
    total = 0
    for proc in procs:
        out, _ = proc.communicate()
        if proc.returncode != 0:
            raise RuntimeError(f"curl failed ({proc.returncode})")
        total += int(out)
    return time.perf_counter() - start, total


def rate(url: str, clients: int, expected: int) -> float:
    seconds, total = fetch([url] * clients)
    if total != expected * clients:
        raise RuntimeError(f"{url}: got {total} bytes, expected {expected * clients}")
    return total / seconds / 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if shutil.which("nginx") is None or shutil.which("curl") is None:
        print("needs nginx (apt-get install -y nginx) and curl", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        root.chmod(0o755)  # nginx workers run as www-data
        data_dir = collect_dataset(
            root,
            args.pairs,
            (0.0, 0.5, 0.0, 0.5),
            samples_per_shard=args.pairs,  # one large shard (the grid has >= pairs points)
        )
        store = DatasetStore(data_dir)
        manifest = store.latest()
        shard = max(manifest.shards, key=lambda s: s.bytes)
        www = root / "www"
        (www / "shards").mkdir(parents=True)
        os.link(data_dir / shard.path, www / shard.path)
        for folder in (data_dir, data_dir / "shards", www, www / "shards"):
            folder.chmod(0o755)
        (www / shard.path).chmod(0o644)
        plan = plan_archive(store, manifest)
        with (www / "archive.tar").open("wb") as f:
            for piece in plan.iter_bytes():
                f.write(piece)

        nginx_port, ours_port = 18480, 0
        (root / "nginx.conf").write_text(NGINX_CONF.format(root=root, port=nginx_port, www=www))
        nginx = subprocess.Popen(["nginx", "-c", str(root / "nginx.conf")])
        ours = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "ssvtp.cli",
                "serve",
                "--data",
                str(data_dir),
                "--port",
                str(ours_port),
            ],
            stdout=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            assert ours.stdout is not None
            match = re.search(r"(http://127\.0\.0\.1:\d+)", ours.stdout.readline())
            if match is None:
                raise RuntimeError("ssvtp serve did not start")
            ours_base = f"{match.group(1)}/api/v1/datasets/{manifest.id}"
            nginx_base = f"http://127.0.0.1:{nginx_port}"
            time.sleep(0.5)
            cases = {
                "shard": (
                    f"{ours_base}/files/{shard.path}",
                    f"{nginx_base}/{shard.path}",
                    shard.bytes,
                ),
                "archive": (f"{ours_base}/archive.tar", f"{nginx_base}/archive.tar", plan.size),
            }
            results: dict[str, dict[str, float]] = {}
            for name, (ours_url, nginx_url, size) in cases.items():
                for clients in (1, 16):
                    best_ours = best_nginx = 0.0
                    for _ in range(args.repeats):
                        best_nginx = max(best_nginx, rate(nginx_url, clients, size))
                        best_ours = max(best_ours, rate(ours_url, clients, size))
                    results[f"{name}_{clients}_clients"] = {
                        "bytes": size,
                        "ours_MB_per_s": round(best_ours, 1),
                        "nginx_MB_per_s": round(best_nginx, 1),
                        "ratio": round(best_ours / best_nginx, 2),
                    }
        finally:
            ours.send_signal(signal.SIGTERM)
            nginx.send_signal(signal.SIGQUIT)
            ours.wait(20)
            nginx.wait(20)
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for key, value in results.items():
            print(key, value)
    return 0


if __name__ == "__main__":
    sys.exit(main())

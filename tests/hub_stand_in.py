"""A stand-in for the Hugging Face Hub's file routes, on loopback, and the split archive it serves.

The server answers what a Hub client sends for a dataset file, the way the Hub does for a file
kept in large-file storage:

- ``HEAD|GET /datasets/OWNER/NAME/resolve/REVISION/FILE``: a 302 to the file's storage URL, with
  ``X-Repo-Commit``, ``X-Linked-Size`` and ``X-Linked-Etag``; a wrong revision, file or repository
  gets a 404 with the Hub's ``X-Error-Code``; a private repository wants its bearer token (401);
- ``HEAD|GET /storage/SHA256``: the bytes, with ``Range`` (206 and ``Content-Range``).

It counts the bytes of every storage response, can be slowed to a rate, and can drop the
connection once after some bytes (a flaky network) or stop answering altogether.
"""

from __future__ import annotations

import hashlib
import re
import shutil
import socket
import subprocess
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from tests.public_data import public_folder

COMMIT = "0123456789abcdef0123456789abcdef01234567"
ARCHIVE = "tvl_dataset_sharded.zip"
_RESOLVE = re.compile(r"^/datasets/([^/]+/[^/]+)/resolve/([^/]+)/(.+)$")
_RANGE = re.compile(r"^bytes=(\d+)-(\d*)$")


@dataclass
class HubRepo:
    files: dict[str, Path]  # name in the repository -> local file
    token: str | None = None  # set: a private repository


@dataclass
class HubState:
    repos: dict[str, HubRepo] = field(default_factory=dict)
    blobs: dict[str, Path] = field(default_factory=dict)  # sha256 -> file
    served_bytes: int = 0
    requests: list[str] = field(default_factory=list)  # "GET /storage/<sha> bytes=a-b"
    rate_bytes_per_s: float | None = None
    drop_after_bytes: int | None = None  # once: the connection is cut after this many bytes
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add_repo(self, repo_id: str, files: list[Path], token: str | None = None) -> None:
        named: dict[str, Path] = {}
        for path in files:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
            self.blobs[digest] = path
            named[path.name] = path
        self.repos[repo_id] = HubRepo(named, token)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: object) -> None:
        pass

    def do_HEAD(self) -> None:
        self._route(body=False)

    def do_GET(self) -> None:
        self._route(body=True)

    def _error(self, status: int, code: str | None = None) -> None:
        self.send_response(status)
        if code:
            self.send_header("X-Error-Code", code)
        self.send_header("Content-Length", "0")
        self.end_headers()

    def _route(self, body: bool) -> None:
        state = self.server.state
        match = _RESOLVE.match(self.path)
        if match:
            repo_id, revision, name = match.groups()
            repo = state.repos.get(repo_id)
            if repo is None:
                return self._error(404, "RepoNotFound")
            if repo.token and self.headers.get("Authorization") != f"Bearer {repo.token}":
                return self._error(401, "RepoNotFound")
            if revision not in ("main", COMMIT):
                return self._error(404, "RevisionNotFound")
            path = repo.files.get(name)
            if path is None:
                return self._error(404, "EntryNotFound")
            digest = _sha(path)
            self.send_response(302)
            self.send_header("Location", f"{self.server.endpoint}/storage/{digest}")
            self.send_header("X-Repo-Commit", COMMIT)
            self.send_header("X-Linked-Size", str(path.stat().st_size))
            self.send_header("X-Linked-Etag", f'"{digest}"')
            self.send_header("ETag", f'"{digest[:16]}"')
            self.send_header("Content-Length", "0")
            self.end_headers()
            return None
        if self.path.startswith("/storage/"):
            path = state.blobs.get(self.path.removeprefix("/storage/"))
            if path is None:
                return self._error(404)
            return self._serve(path, body)
        return self._error(404)

    def _serve(self, path: Path, body: bool) -> None:
        state = self.server.state
        size = path.stat().st_size
        start, end = 0, size
        wanted = self.headers.get("Range")
        if wanted:
            match = _RANGE.match(wanted.strip())
            if match is None or int(match.group(1)) >= size:
                self.send_response(416)
                self.send_header("Content-Range", f"bytes */{size}")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            start = int(match.group(1))
            end = min(size, int(match.group(2)) + 1) if match.group(2) else size
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{end - 1}/{size}")
        else:
            self.send_response(200)
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("ETag", f'"{_sha(path)}"')
        self.send_header("Content-Length", str(end - start))
        self.end_headers()
        if not body:
            return
        with state.lock:
            state.requests.append(f"GET {self.path} bytes={start}-{end - 1}")
        with path.open("rb") as f:
            f.seek(start)
            position = start
            while position < end:
                piece = f.read(min(64 * 1024, end - position))
                cut = False
                with state.lock:
                    if state.drop_after_bytes is not None:
                        if state.drop_after_bytes <= len(piece):
                            piece, cut = piece[: state.drop_after_bytes], True
                            state.drop_after_bytes = None
                        else:
                            state.drop_after_bytes -= len(piece)
                    state.served_bytes += len(piece)
                try:
                    self.wfile.write(piece)
                    self.wfile.flush()
                    if cut:  # a flaky network: the connection ends mid-body
                        self.close_connection = True
                        self.connection.shutdown(socket.SHUT_RDWR)
                        return
                except OSError:  # the client went away
                    return
                position += len(piece)
                if state.rate_bytes_per_s:
                    time.sleep(len(piece) / state.rate_bytes_per_s)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    state: HubState

    @property
    def endpoint(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}"


@dataclass
class HubStandIn:
    state: HubState
    server: _Server
    thread: threading.Thread

    @property
    def endpoint(self) -> str:
        return self.server.endpoint

    def stop(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(5)


def start_hub(state: HubState) -> HubStandIn:
    server = _Server(("127.0.0.1", 0), _Handler)
    server.state = state
    thread = threading.Thread(target=server.serve_forever, name="hub-stand-in", daemon=True)
    thread.start()
    return HubStandIn(state, server, thread)


def split_archive(
    root: Path,
    *,
    pairs: int = 24,
    test_pairs: int = 6,
    unrelated_bytes: int = 4 * 1024 * 1024,
    split: str = "1m",
    zip64: bool = True,
    frame_size: tuple[int, int] = (640, 360),
    noise_seed: int | None = 1,
    unrelated_files: int = 0,
) -> list[Path]:
    """``tvl_dataset/ssvtp/`` (the public layout) beside ``tvl_dataset/hct/`` (one large
    incompressible file, and ``unrelated_files`` small ones), zipped by Info-ZIP's ``zip -s``
    into ``root/parts/``; ``zip64`` forces the ZIP64 records (``-fz``). The parts, in disk order.
    """
    if shutil.which("zip") is None:
        raise RuntimeError("needs Info-ZIP's zip (apt-get install zip)")
    tree = root / "tree" / "tvl_dataset"
    public_folder(
        tree / "ssvtp",
        n_train=pairs - test_pairs,
        n_test=test_pairs,
        frame_size=frame_size,
        noise_seed=noise_seed,
    )
    hct = tree / "hct"
    hct.mkdir()
    with (hct / "data.bin").open("wb") as out:
        seed = hashlib.sha256(b"unrelated").digest()
        written = 0
        while written < unrelated_bytes:  # incompressible, cheap to make
            block = hashlib.shake_256(seed + written.to_bytes(8, "little")).digest(1 << 20)
            out.write(block[: unrelated_bytes - written])
            written += len(block)
    for k in range(unrelated_files):
        (hct / f"frame_{k}.txt").write_text(f"unrelated member {k}\n")
    out_dir = root / "parts"
    out_dir.mkdir()
    command = ["zip", "-q", "-r", "-s", split, *(["-fz"] if zip64 else [])]
    subprocess.run([*command, str(out_dir / ARCHIVE), "tvl_dataset"], cwd=tree.parent, check=True)
    return sorted(out_dir.iterdir(), key=lambda p: (p.suffix == ".zip", p.name))

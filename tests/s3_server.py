"""A real S3-compatible server on loopback for the shard-store tests: moto's standalone server.

Started by the test, in this process (moto keeps its buckets in memory, so stopping the server
and starting it again on the same port is an outage that loses nothing, as a real server's
restart). The tests skip when the ``s3`` extra (boto3) or moto is not installed.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

CREDENTIALS = {
    "AWS_ACCESS_KEY_ID": "testing",
    "AWS_SECRET_ACCESS_KEY": "testing",
    "AWS_DEFAULT_REGION": "us-east-1",
}


@dataclass
class S3Server:
    port: int
    server: Any

    @property
    def endpoint(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def stop(self) -> None:
        self.server.stop()

    def start_again(self) -> None:
        from moto.server import ThreadedMotoServer

        self.server = ThreadedMotoServer(ip_address="127.0.0.1", port=self.port, verbose=False)
        self.server.start()

    def client(self) -> Any:
        from schemas.object_store import s3_client

        return s3_client(self.endpoint)


@pytest.fixture
def s3(monkeypatch: pytest.MonkeyPatch) -> Iterator[S3Server]:
    """A running server, credentials and ``AWS_ENDPOINT_URL`` in the environment (the standard
    chain, as a lab would set them)."""
    pytest.importorskip("boto3", reason="needs the s3 extra (pip install -e '.[s3]')")
    server_module = pytest.importorskip("moto.server", reason="needs moto (the test-s3 extra)")
    for name, value in CREDENTIALS.items():
        monkeypatch.setenv(name, value)
    for name in ("AWS_PROFILE", "AWS_CONFIG_FILE", "AWS_SHARED_CREDENTIALS_FILE"):
        monkeypatch.delenv(name, raising=False)
    server = server_module.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    port = int(server.get_host_and_port()[1])
    monkeypatch.setenv("AWS_ENDPOINT_URL", f"http://127.0.0.1:{port}")
    running = S3Server(port, server)
    yield running
    running.stop()


def subprocess_s3_env(server: S3Server) -> dict[str, str]:
    env = dict(os.environ)
    env.update(CREDENTIALS, AWS_ENDPOINT_URL=server.endpoint)
    return env

"""What every request passes before a route sees it, as one pure ASGI middleware.

- **Host** (DNS rebinding): a page on another site can make a browser send requests to
  ``127.0.0.1`` under the attacker's host name. Only IP literals, ``localhost`` and the names
  configured in ``allowed_hosts`` are answered; anything else gets 400.
- **Token before body**: every request that can change state (any method but GET, HEAD and
  OPTIONS) must carry the operator token, checked from the headers before one byte of the body
  is read, so an unauthenticated client cannot make the server read or parse anything.
- **Body limits** per route: a declared ``Content-Length`` above the route's limit is refused at
  once (413), a streamed body is cut off as soon as it passes it.
- **Security headers** on every answer: no framing by other sites (``X-Frame-Options: DENY``,
  ``frame-ancestors 'none'``), a restrictive Content-Security-Policy (the operator page loads
  only its own script, style and images), no MIME sniffing, no referrer.
"""

from __future__ import annotations

import ipaddress
import json
import re
import secrets
from collections.abc import Sequence
from dataclasses import dataclass

from fastapi import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api.auth import TOKEN_HINT

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
KIB = 1024


@dataclass(frozen=True)
class BodyLimit:
    method: str
    path: re.Pattern[str]
    max_bytes: int


# The largest body each state-changing route takes; others take DEFAULT_BODY_LIMIT.
BODY_LIMITS: tuple[BodyLimit, ...] = (
    # a checkpoint file: the route itself holds it to the size its draft declares
    BodyLimit("PUT", re.compile(r"^/api/v1/checkpoints/uploads/[^/]+/files/[^/]+$"), 1024**3),
    # a draft manifest carries the whole training configuration and the dataset's shard list
    BodyLimit("POST", re.compile(r"^/api/v1/checkpoints/uploads$"), 4 * 1024**2),
    # a prompt confirmation: a surface description of at most 2000 characters
    BodyLimit("POST", re.compile(r"^/api/v1/collector/prompts/[^/]+/confirm$"), 16 * KIB),
)
DEFAULT_BODY_LIMIT = 4 * KIB  # pause, resume, stop, commit: no body to speak of

PAGE_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
    "connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; "
    "frame-ancestors 'none'"
)
# FastAPI's /docs page is an inline script that loads Swagger UI from its CDN
DOCS_CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; "
    "style-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; "
    "img-src 'self' data: https://fastapi.tiangolo.com; object-src 'none'; base-uri 'none'; "
    "frame-ancestors 'none'"
)
SECURITY_HEADERS: tuple[tuple[bytes, bytes], ...] = (
    (b"x-frame-options", b"DENY"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"cross-origin-opener-policy", b"same-origin"),
)


def host_allowed(host_header: str, allowed_hosts: Sequence[str]) -> bool:
    """An IP literal, ``localhost`` or a configured name (``*`` allows any), port ignored."""
    if "*" in allowed_hosts:
        return True
    host = host_header.strip().lower()
    if host.startswith("["):  # [v6]:port
        host = host[1:].split("]", 1)[0]
    elif host.count(":") == 1:
        host = host.split(":", 1)[0]
    try:
        ipaddress.ip_address(host)
        return True
    except ValueError:
        pass
    host = host.rstrip(".")
    return host == "localhost" or host in {name.lower().rstrip(".") for name in allowed_hosts}


def body_limit(method: str, path: str) -> int:
    for limit in BODY_LIMITS:
        if limit.method == method and limit.path.match(path):
            return limit.max_bytes
    return DEFAULT_BODY_LIMIT


class RequestGuard:
    def __init__(self, app: ASGIApp, *, token: str, allowed_hosts: Sequence[str] = ()) -> None:
        self.app = app
        self.token = token.encode()
        self.allowed_hosts = tuple(allowed_hosts)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path: str = scope["path"]
        headers = {k.decode("latin-1").lower(): v for k, v in scope["headers"]}
        send = _with_security_headers(send, DOCS_CSP if path.startswith("/docs") else PAGE_CSP)
        host = headers.get("host")
        if host is not None and not host_allowed(host.decode("latin-1"), self.allowed_hosts):
            await _refuse(
                send,
                400,
                f"this server does not answer to the host name {host.decode('latin-1')!r}; "
                "use its IP address or add the name to the allowed hosts "
                "(collector.http.allowed_hosts, or --allowed-host for ssvtp serve)",
            )
            return
        method: str = scope["method"]
        if method in SAFE_METHODS:
            await self.app(scope, receive, send)
            return
        if not self._authorized(headers.get("authorization")):
            await _refuse(send, 401, TOKEN_HINT, {b"www-authenticate": b"Bearer"})
            return
        limit = body_limit(method, path)
        declared = headers.get("content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            await _refuse(send, 413, _too_large(limit))
            return
        await self.app(scope, _limited(receive, limit), send)

    def _authorized(self, header: bytes | None) -> bool:
        if header is None:
            return False
        scheme, _, credentials = header.partition(b" ")
        # compare in constant time so response timing leaks nothing about the token
        return scheme.lower() == b"bearer" and secrets.compare_digest(
            credentials.strip(), self.token
        )


def _limited(receive: Receive, limit: int) -> Receive:
    received = 0

    async def wrapped() -> Message:
        nonlocal received
        message = await receive()
        if message["type"] == "http.request":
            received += len(message.get("body", b""))
            if received > limit:
                raise HTTPException(
                    413, f"the body is larger than this route takes ({limit} bytes)"
                )
        return message

    return wrapped


def _too_large(limit: int) -> str:
    return f"the body is larger than this route takes ({limit} bytes)"


def _with_security_headers(send: Send, csp: str) -> Send:
    async def wrapped(message: Message) -> None:
        if message["type"] == "http.response.start":
            present = {name.lower() for name, _ in message.get("headers", [])}
            extra = [(k, v) for k, v in SECURITY_HEADERS if k not in present]
            if b"content-security-policy" not in present:
                extra.append((b"content-security-policy", csp.encode()))
            message = {**message, "headers": [*message.get("headers", []), *extra]}
        await send(message)

    return wrapped


async def _refuse(
    send: Send, status: int, detail: str, headers: dict[bytes, bytes] | None = None
) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                *(headers or {}).items(),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})

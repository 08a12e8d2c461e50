"""The operator token: one bearer secret per data directory, needed for every state change.

Reading is open; confirming a reset, pausing, resuming and stopping need
``Authorization: Bearer <token>``. The token is generated on first start into
``DATA_DIR/operator_token`` (mode 0600) and printed once by the caller.
"""

from __future__ import annotations

import logging
import os
import secrets
import stat
from pathlib import Path
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from schemas.errors import SsvtpError

TOKEN_FILENAME = "operator_token"
TOKEN_HINT = (
    "the operator token is missing or wrong. It is in DATA_DIR/operator_token on the collector "
    "machine (printed once when the collector first started); send it as "
    "'Authorization: Bearer <token>'"
)

log = logging.getLogger(__name__)


class TokenError(SsvtpError):
    """The token file exists but cannot be used; the message says what to do."""


def token_path(data_dir: Path) -> Path:
    return data_dir / TOKEN_FILENAME


def _create(path: Path) -> str | None:
    """Write a new token to ``path`` unless it exists; None if another process got there first.

    The token is written and fsynced in a private temporary file that is then hard-linked into
    place: the link is atomic and refuses to replace, so nobody ever reads a half-written token
    and two processes starting at once agree on one.
    """
    token = secrets.token_urlsafe(32)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        try:
            os.write(fd, (token + "\n").encode("ascii"))
            os.fsync(fd)
        finally:
            os.close(fd)
        os.link(tmp, path)
    except FileExistsError:
        return None
    finally:
        tmp.unlink(missing_ok=True)
    return token


def ensure_token(data_dir: Path) -> tuple[str, bool]:
    """The operator token of ``data_dir`` and whether it was created just now.

    A token file readable by others is tightened to 0600 (with a warning) rather than trusted.
    """
    path = token_path(data_dir)
    if not path.exists():
        try:
            data_dir.mkdir(parents=True, exist_ok=True)
            token = _create(path)
        except OSError as err:
            raise TokenError(
                f"cannot create the operator token {path}: {err.strerror or err}"
            ) from None
        if token is not None:
            return token, True
    try:
        mode = stat.S_IMODE(path.stat().st_mode)
        token = path.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as err:
        raise TokenError(f"cannot read the operator token {path}: {err}") from err
    if mode & 0o077:
        log.warning("operator token %s had mode %o; tightening it to 0600", path, mode)
        os.chmod(path, 0o600)
    if not token or any(c.isspace() for c in token):
        raise TokenError(
            f"the operator token file {path} is empty or garbled; delete it and restart "
            "to get a new token"
        )
    return token, False


_bearer = HTTPBearer(
    auto_error=False,
    scheme_name="OperatorToken",
    description="The operator token from DATA_DIR/operator_token.",
)


def unauthorized(detail: str = TOKEN_HINT) -> HTTPException:
    return HTTPException(
        status_code=status.HTTP_401_UNAUTHORIZED,
        detail=detail,
        headers={"WWW-Authenticate": "Bearer"},
    )


def require_operator(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Refuse (401) unless the request carries the operator token as a bearer credential."""
    expected: str = request.app.state.operator_token
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise unauthorized()
    # compare bytes in constant time so response timing leaks nothing about the token
    if not secrets.compare_digest(credentials.credentials.encode(), expected.encode()):
        raise unauthorized()


OperatorToken = Annotated[None, Depends(require_operator)]

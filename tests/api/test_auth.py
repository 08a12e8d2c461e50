"""The operator token file: created once with mode 0600, then reused."""

from __future__ import annotations

import os
import stat
import threading
from pathlib import Path

import pytest

from api.auth import TokenError, ensure_token, token_path


def test_token_created_with_mode_0600_and_reused(tmp_path: Path) -> None:
    data_dir = tmp_path / "data"  # does not exist yet: ensure_token makes it
    token, created = ensure_token(data_dir)
    assert created
    assert len(token) >= 32
    path = token_path(data_dir)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert path.read_text().strip() == token

    again, created_again = ensure_token(data_dir)
    assert (again, created_again) == (token, False)


def test_tokens_differ_between_data_dirs(tmp_path: Path) -> None:
    assert ensure_token(tmp_path / "a")[0] != ensure_token(tmp_path / "b")[0]


def test_concurrent_first_starts_agree_on_one_token(tmp_path: Path) -> None:
    results: list[tuple[str, bool]] = []
    threads = [
        threading.Thread(target=lambda: results.append(ensure_token(tmp_path))) for _ in range(8)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len({token for token, _ in results}) == 1
    assert sum(created for _, created in results) == 1


def test_loose_permissions_are_tightened(tmp_path: Path) -> None:
    token, _ = ensure_token(tmp_path)
    os.chmod(token_path(tmp_path), 0o644)
    assert ensure_token(tmp_path) == (token, False)
    assert stat.S_IMODE(token_path(tmp_path).stat().st_mode) == 0o600


def test_no_temporary_files_left_behind(tmp_path: Path) -> None:
    ensure_token(tmp_path)
    ensure_token(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["operator_token"]


@pytest.mark.parametrize("content", ["", "\n", "two words\n"])
def test_empty_or_garbled_token_file_is_refused_clearly(tmp_path: Path, content: str) -> None:
    token_path(tmp_path).write_text(content)
    os.chmod(token_path(tmp_path), 0o600)
    with pytest.raises(TokenError, match="delete it"):
        ensure_token(tmp_path)

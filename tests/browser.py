"""Headless Chromium for page tests: Debian's chromium driven by Playwright (no download)."""

from __future__ import annotations

from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
# The background-networking flags keep Chromium from dialling out on a closed network.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

# Playwright's expectations wait 5 s by default; on a shared 2-core machine under load a page
# has missed that by a second (issue 11's notes), so they wait longer. A failure still fails.
EXPECT_TIMEOUT_MS = 20_000

needs_chromium = pytest.mark.skipif(
    not CHROMIUM.exists(), reason=f"needs Debian's chromium at {CHROMIUM} (apt install chromium)"
)

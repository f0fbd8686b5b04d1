"""What the browser tests share: Debian's Chromium (skip without it, fail in CI), its flags and
the screenshot folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists():
    if os.environ.get("GROUNDOPS_REQUIRE_BROWSER"):
        raise RuntimeError("CI needs Debian's chromium at /usr/bin/chromium (apt-get install "
                           "chromium)")
    pytest.skip("Debian's chromium is not installed (apt-get install chromium)",
                allow_module_level=True)

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
"""Chromium flags: headless, and nothing that reaches for the network."""
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
SHOTS = ARTIFACTS / "screenshots"
VIEWPORT = {"width": 1600, "height": 1000}

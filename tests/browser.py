"""Open a page in headless Chromium (Debian's, installed by the set-up) and read it back."""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

#: Flags for a sandboxed CI machine with no network (see the machine notes: without the
#: background-networking flags Chromium keeps dialling out and logging refusals).
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-logging=stderr",
    "--v=0",
    "--virtual-time-budget=5000",
)


@dataclass
class PageLoad:
    dom: str
    console_errors: list[str]

    def attribute(self, name: str) -> str | None:
        m = re.search(rf'<body[^>]*\b{re.escape(name)}="([^"]*)"', self.dom)
        return m.group(1) if m else None


def load_page(path: Path, timeout_s: float = 120.0) -> PageLoad:
    """The page's DOM after load, and the console errors Chromium logged."""
    if CHROMIUM is None:
        raise RuntimeError("chromium is not installed (scripts/setup.sh installs it)")
    with tempfile.TemporaryDirectory() as profile:
        done = subprocess.run(
            [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "--dump-dom", path.resolve().as_uri()],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    errors = [
        line
        for line in done.stderr.splitlines()
        if "CONSOLE" in line and ("Uncaught" in line or ":ERROR:" in line or "Error" in line)
    ]
    return PageLoad(done.stdout, errors)

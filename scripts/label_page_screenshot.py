"""Regenerate docs/images/label-page.png: the labelling page on a people-ranked BabyAI round,
in Debian's chromium through Playwright (the same path as tests/test_label_page.py).

    python scripts/label_page_screenshot.py
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TASK = "clear_of_walls"


def main() -> None:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "GOALBANK_HOME": f"{tmp}/bank", "COLUMNS": "400"}
        subprocess.run([sys.executable, "-m", "goalbank.cli.app", "tune", TASK, "--rollouts", "10"], env=env,
                       capture_output=True)
        (run,) = Path(f"{tmp}/bank/runs/{TASK}").glob("labelled-*")
        server = subprocess.Popen([sys.executable, "-m", "goalbank.cli.app", "label", str(run), "--port", "8799",
                                   "--rater", "ana"], stdout=subprocess.PIPE, text=True, env=env)
        try:
            url = None
            while url is None:
                found = re.search(r"open (http://\S+)", server.stdout.readline())  # type: ignore[union-attr]
                url = found.group(1) if found else None
            time.sleep(2)
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=["--no-sandbox"])
                page = browser.new_page(viewport={"width": 760, "height": 560})
                page.goto(url)
                page.wait_for_function("document.body.dataset.done === '0'")
                page.wait_for_timeout(1500)  # a few frames into the episodes
                out = ROOT / "docs" / "images" / "label-page.png"
                page.screenshot(path=str(out))
                browser.close()
                print(f"wrote {out}")
        finally:
            server.send_signal(signal.SIGTERM)
            server.wait(timeout=10)


if __name__ == "__main__":
    main()

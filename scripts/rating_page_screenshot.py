"""Screenshot of the rating page (`hireps rate`) showing its first query, for the docs.

Starts `hireps rate CONFIG` (default configs/arl_fivelink_person.toml) into a temporary
run folder on a free port, opens the page in headless Debian chromium (Playwright),
waits for the first query, lets the rollout animate, moves the slider and saves the
page; then stops the run (nothing is rated).

    .venv/bin/python scripts/rating_page_screenshot.py --out docs/figures/rating_page.png
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "arl_fivelink_person.toml")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "rating_page.png")
    ap.add_argument("--rating", type=float, default=620.0, help="where the slider is moved to")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        hireps = Path(sys.executable).parent / "hireps"
        p = subprocess.Popen([str(hireps), "rate", str(args.config), "--port", "0", "--out", f"{tmp}/run",
                              "--no-progress"], stderr=subprocess.PIPE, text=True)
        try:
            url = next(m.group(1) for line in p.stderr if (m := re.search(r"(http://\S+/)", line)))
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=args.chromium, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 900, "height": 660})
                page.goto(url)
                page.wait_for_selector("#submit:enabled", timeout=600_000)
                time.sleep(1.5)  # part of the movement drawn
                page.locator("#rating").fill(f"{args.rating:g}")
                args.out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(args.out))
                browser.close()
        finally:
            p.kill()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

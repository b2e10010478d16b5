"""Every HTML page the bench writes, opened in a real browser (headless Chromium, driven through
chromedriver's W3C WebDriver protocol on loopback): the verdict is in the first 1280x800
viewport and every image has loaded. Skipped, saying why, where no browser is installed.

The pages: a passing and a failing run, their overlay, a reproduction page, and the report of a
small campaign (three cells, one of them on a plant stuck in its friction, which fails). With
``BENCH_SCREENSHOTS=DIR`` each page is kept there as ``<page>.png`` (the first screen) and
``<page>-full.png`` (the whole page), for a person to look at."""

from __future__ import annotations

import base64
import importlib.util
import json
import os
import shutil
import socket
import subprocess
import textwrap
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from bench.cli import main
from tests.bench.campaign_support import bench, scenario_toml

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
VIEWPORT = (1280, 800)

pytestmark = pytest.mark.skipif(
    CHROMIUM is None or CHROMEDRIVER is None,
    reason="no headless browser: install Debian's chromium and chromium-driver "
    "(apt-get install -y chromium chromium-driver)",
)

#: what the page's verdict is, per page: a CSS selector of its element
VERDICT = {
    "run": "#verdict",
    "overlay": "#verdict",
    "reproduction": "body > p",
    "campaign": "#verdict",
}
PAGES = ["run-pass", "run-fail", "overlay", "reproduction", "campaign"]
#: the campaign of the campaign page: one plant passes, a softer one passes, one stuck in its
#: friction fails (the rig barely moves: the error grows past the site tolerance)
CAMPAIGN = """\
name = "look"
description = "a nominal plant, a softer one and a machine stuck in its friction"
scenarios = ["short.toml"]
controllers = ["pid"]
rrd = "none"
cell_timeout_s = 300
[[perturb]]
name = "nominal"
[[perturb]]
name = "soft-friction"
"friction.sigma2_N_s_per_m" = 0.5
[[perturb]]
name = "stuck"
"friction.stiction_force_N" = 1000
"friction.coulomb_force_N" = 1000
"""
FAILING_CELL = "short__pid__stuck__seed0"

_CHECK = """
const verdict = document.querySelector(arguments[0]);
const box = verdict ? verdict.getBoundingClientRect() : null;
return {
  verdict: verdict ? verdict.textContent.trim().slice(0, 200) : null,
  top: box ? box.top : null, bottom: box ? box.bottom : null,
  viewport: [window.innerWidth, window.innerHeight],
  images: Array.from(document.images).map(i => [i.getAttribute('src'), i.complete, i.naturalWidth]),
};
"""


class Browser:
    """A headless Chromium session through chromedriver (HTTP on 127.0.0.1 only)."""

    def __init__(self) -> None:
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            self.port = sock.getsockname()[1]
        assert CHROMEDRIVER is not None and CHROMIUM is not None
        self.driver = subprocess.Popen(
            [CHROMEDRIVER, f"--port={self.port}", "--allowed-ips=127.0.0.1"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 30  # liveness guard only
        while True:
            try:
                self._call("GET", "/status")
                break
            except OSError:
                if time.monotonic() > deadline:
                    self.driver.kill()
                    raise
                time.sleep(0.1)
        width, height = VIEWPORT
        caps = {
            "capabilities": {
                "alwaysMatch": {
                    "goog:chromeOptions": {
                        "binary": CHROMIUM,
                        "args": [
                            "--headless=new",
                            "--no-sandbox",
                            "--disable-gpu",
                            "--hide-scrollbars",
                            f"--window-size={width},{height}",
                        ],
                    }
                }
            }
        }
        self.session = self._call("POST", "/session", caps)["sessionId"]
        # the viewport (the window's inner size) is VIEWPORT: the window is grown by its frame
        self.call("POST", "/window/rect", {"width": width, "height": height})
        inner = self.script("return [window.innerWidth, window.innerHeight];")
        self.call(
            "POST",
            "/window/rect",
            {"width": 2 * width - inner[0], "height": 2 * height - inner[1]},
        )

    def _call(self, method: str, path: str, body: Any = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        request = urllib.request.Request(
            f"http://127.0.0.1:{self.port}{path}",
            data=data,
            method=method,
            headers={"Content-Type": "application/json"},
        )
        with urllib.request.urlopen(request, timeout=120) as reply:
            return json.loads(reply.read())["value"]

    def call(self, method: str, path: str, body: Any = None) -> Any:
        return self._call(method, f"/session/{self.session}{path}", body)

    def open(self, url: str) -> None:
        self.call("POST", "/url", {"url": url})  # returns when the page (and images) loaded

    def script(self, source: str, *args: Any) -> Any:
        return self.call("POST", "/execute/sync", {"script": source, "args": list(args)})

    def screenshot(self, path: Path) -> None:
        path.write_bytes(base64.b64decode(self.call("GET", "/screenshot")))

    def full_screenshot(self, path: Path) -> None:
        """The whole page: the window grown to the page's height for the shot, then back."""
        rect = self.call("GET", "/window/rect")
        inner = self.script("return [window.innerHeight, document.documentElement.scrollHeight];")
        grown = rect["height"] + max(0, inner[1] - inner[0])
        self.call("POST", "/window/rect", {"width": rect["width"], "height": grown})
        try:
            self.screenshot(path)
        finally:
            self.call("POST", "/window/rect", {"width": rect["width"], "height": rect["height"]})

    def close(self) -> None:
        try:
            self._call("DELETE", f"/session/{self.session}")
        finally:
            self.driver.terminate()
            self.driver.wait(10)


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    b = Browser()
    try:
        yield b
    finally:
        b.close()


def _campaign(root: Path) -> Path | None:
    """``bench campaign`` of :data:`CAMPAIGN`, as a user types it; None without Dask."""
    if any(importlib.util.find_spec(m) is None for m in ("distributed", "pyarrow")):
        return None
    folder = root / "campaign"
    folder.mkdir()
    (folder / "short.toml").write_text(
        scenario_toml("short", duration_s=4.0, final_error_mm_max=0.5)
    )
    (folder / "look.toml").write_text(textwrap.dedent(CAMPAIGN))
    out = folder / "out"
    done = bench("campaign", str(folder / "look.toml"), "--out", str(out), "--workers", "1")
    assert done.returncode == 1, done.stdout + done.stderr  # one cell fails: the DUT's fault
    assert "3 cells: 2 pass, 1 fail" in done.stdout, done.stdout
    return out / "report.html"


@pytest.fixture(scope="module")
def pages(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path | None]:
    """A passing and a failing run (each with its report), their overlay, a reproduction page
    of those two runs, and a small campaign's report."""
    root = tmp_path_factory.mktemp("pages")
    runs = {}
    for name, argv in (
        ("pass", ["exp1"]),
        ("fail", ["exp2", "--controller", "baseline"]),
    ):
        code = main(["run", *argv, "--out", str(root / name), "--no-rrd", "--quiet"])
        assert code == (0 if name == "pass" else 1)
        runs[name] = root / name
    assert main(["report", str(runs["pass"]), str(runs["fail"]), "-o", str(root / "overlay")]) == 0
    from bench.record.run_data import read_run
    from bench.report.reproduce import write_reproduction

    cells = {
        ("exp1", "lugre"): read_run(runs["pass"]),
        ("exp2", "baseline"): read_run(runs["fail"]),
    }
    reproduction = write_reproduction(cells, root / "reproduction")
    return {
        "run-pass": runs["pass"] / "report.html",
        "run-fail": runs["fail"] / "report.html",
        "overlay": root / "overlay" / "report.html",
        "reproduction": reproduction,
        "campaign": _campaign(root),
    }


@pytest.mark.parametrize("page", PAGES)
def test_the_verdict_is_in_the_first_screen_and_every_image_loads(
    browser: Browser, pages: dict[str, Path | None], page: str, tmp_path: Path
) -> None:
    path = pages[page]
    if path is None:
        pytest.skip("no campaign: bench campaign needs distributed and pyarrow")
    browser.open(path.resolve().as_uri())
    found = browser.script(_CHECK, VERDICT[page.split("-")[0]])
    shots = Path(os.environ["BENCH_SCREENSHOTS"]) if os.environ.get("BENCH_SCREENSHOTS") else None
    browser.screenshot((shots or tmp_path) / f"{page}.png")
    if shots is not None:
        browser.full_screenshot(shots / f"{page}-full.png")
    assert found["viewport"] == list(VIEWPORT), found["viewport"]
    assert found["verdict"], f"{path.name}: no verdict element"
    assert 0 <= found["top"] and found["bottom"] <= VIEWPORT[1], found
    images = found["images"]
    assert images, f"{page}: no image on the page"
    broken = [src for src, complete, width in images if not complete or width == 0]
    assert not broken, f"{page}: images that did not load: {broken}"
    if page.startswith("run"):
        word = "PASS" if page == "run-pass" else "FAIL"
        assert found["verdict"].startswith(word), found["verdict"]
        # the metrics against their limits follow the banner in the same first screen
        table = browser.script(
            "const t = document.querySelector('table.measurements');"
            "return t ? [t.getBoundingClientRect().top, t.rows.length] : null;"
        )
        assert table is not None and table[0] < VIEWPORT[1] and table[1] > 3, table
    if page == "campaign":
        assert found["verdict"].startswith("FAIL"), found["verdict"]
        assert "2 of 3 cells passed, 1 failed" in found["verdict"], found["verdict"]
        # the failed cell, its reason and the link to its own report, in the banner
        links = browser.script(
            "return Array.from(document.querySelectorAll('#verdict a'))"
            ".map(a => [a.textContent, a.getAttribute('href')]);"
        )
        assert links == [[FAILING_CELL, f"runs/{FAILING_CELL}/report.html"]], links
        assert (path.parent / links[0][1]).is_file()
        assert "exceeds its limit 0.5 mm (final_error_mm)" in found["verdict"]
        # the figures name their metric in words with its unit
        alts = browser.script("return Array.from(document.images).map(i => i.alt);")
        assert "final error / mm" in alts, alts


def test_a_broken_image_is_seen(browser: Browser, tmp_path: Path) -> None:
    """The check above would catch a figure that did not load."""
    page = tmp_path / "broken.html"
    page.write_text('<div id="verdict">PASS</div><img src="missing.png">', encoding="utf-8")
    browser.open(page.as_uri())
    found = browser.script(_CHECK, "#verdict")
    assert found["images"] == [["missing.png", True, 0]]

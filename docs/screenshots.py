"""Screenshots of the rerun web viewer for docs/screenshots/: each recording is served by
``rerun --web-viewer`` (the command README gives for a machine without a screen) and
photographed by headless Chromium through Playwright, after the viewer has loaded it.

    python docs/screenshots.py --out docs/screenshots run=runs/fixed_demand.rrd phase=runs/bilinear_nesc.rrd

Needs Playwright (``pip install playwright``) and a Chromium: Debian's (``apt install chromium``)
is used when it is there, ``CHROMIUM=/path`` chooses another. Not a dependency of nesc-cosim:
the pictures are for readers of the docs, and a test cannot judge how they look.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

# WebGL without a GPU: Chromium's software renderer (SwiftShader)
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                 "--enable-webgl", "--no-sandbox"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise RuntimeError(f"the web viewer did not listen on port {port} within {timeout:g} s")


def shoot(rrd: Path, png: Path, *, chromium: str, width: int, height: int, settle: float) -> None:
    """One recording: serve it, open the viewer, wait until it has drawn, save the page."""
    from playwright.sync_api import sync_playwright

    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    web, grpc = _free_port(), _free_port()
    server = subprocess.Popen([rerun, "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(web),
                               "--port", str(grpc), str(rrd)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env={**os.environ, "BROWSER": "true"},    # BROWSER=true: no browser of its own
                              start_new_session=True)                   # its viewer process with it, below
    try:
        _wait_port(web, 30.0)
        url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url)
            page.wait_for_selector("canvas", timeout=60_000)
            time.sleep(settle)              # the wasm viewer loads, receives the data and lays it out
            # (with the software rasterizer a long recording takes a while: its latency shows top left)
            png.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(png))
            browser.close()
    finally:      # the rerun command runs the viewer in a child process: the whole group goes
        try:
            os.killpg(server.pid, signal.SIGTERM)
            server.wait(10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(server.pid, signal.SIGKILL)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("shots", nargs="+", help="NAME=RECORDING.rrd: saved as OUT/NAME.png")
    ap.add_argument("--out", default="docs/screenshots")
    ap.add_argument("--size", default="1600x1000", help="the page, WIDTHxHEIGHT pixels")
    ap.add_argument("--settle", type=float, default=20.0, help="seconds to wait after the page opened")
    a = ap.parse_args(argv)
    chromium = os.environ.get("CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    if not chromium:
        print("screenshots: no Chromium found (apt install chromium, or set CHROMIUM=/path)", file=sys.stderr)
        return 2
    width, height = (int(x) for x in a.size.split("x"))
    for shot in a.shots:
        name, _, file = shot.partition("=")
        if not file or not Path(file).is_file():
            print(f"screenshots: {shot!r}: give NAME=RECORDING.rrd of an existing file", file=sys.stderr)
            return 2
        png = Path(a.out) / f"{name}.png"
        shoot(Path(file), png, chromium=chromium, width=width, height=height, settle=a.settle)
        print(f"{png}  ({file})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``simulate --rerun serve``: the web viewer, loaded in headless Chromium, renders the run.

Chromium is Debian's (``.ci/run`` installs it), driven through playwright with
``executable_path``; playwright never downloads a browser here. The check is on
pixels: the viewer showing the run must contain the colours of the logged
series (none of which the viewer's own chrome uses), where the same viewer
without a recording (its welcome screen) shows none.
"""

from __future__ import annotations

import io
import os
import queue
import shutil
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

CHROMIUM = next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser"),
                             "/usr/bin/chromium") if p and os.path.exists(p)), None)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no chromium executable (PATH or /usr/bin/chromium); .ci/run installs Debian's",
)

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
#: Colours of the logged data (the logger's palette): actual state, prediction/average.
DATA_COLOURS = ((31, 119, 180), (214, 39, 40), (148, 103, 189))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _data_pixels(png: bytes) -> tuple[int, np.ndarray]:
    import matplotlib.image as mpimg

    img = (mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255).round().astype(int)
    n = sum(int((np.abs(img - np.array(c)).max(axis=-1) <= 12).sum()) for c in DATA_COLOURS)
    return n, img


def _poll(page, done, timeout_s: float) -> tuple[int, np.ndarray]:
    """Screenshot ``page`` about every second until ``done(n_data_pixels, image)`` or timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        page.wait_for_timeout(1000)
        n, img = _data_pixels(page.screenshot())
        if done(n, img) or time.monotonic() > deadline:
            return n, img


@pytest.fixture
def served_run():
    web, grpc = _free_port(), _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "magnus_mpc", "simulate", "--duration", "30", "--json",
         "--rerun", f"serve:{web}:{grpc}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, RERUN_ANALYTICS="false"))
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stderr], daemon=True).start()
    url, deadline = None, time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                if proc.poll() is not None:
                    break
                continue
            if "web viewer at" in line:
                url = line.split("web viewer at", 1)[1].split()[0]
            if "serving the run" in line:  # the run is finished and fully sent
                break
        else:
            pytest.fail("simulate --rerun serve did not finish its run within 120 s")
        assert proc.poll() is None, "the serving process exited early"
        assert url is not None and url.startswith(f"http://localhost:{web}/?url=")
        yield url, web
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_web_viewer_renders_the_run(served_run, tmp_path):
    from playwright.sync_api import sync_playwright

    url, web = served_run
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=CHROMIUM, headless=True, args=FLAGS,
            viewport={"width": 1024, "height": 640})
        try:
            page = ctx.new_page()
            page.goto("about:blank")
            blank, blank_img = _data_pixels(page.screenshot())
            # the same viewer with no recording: its welcome screen, once it has booted
            page.goto(f"http://localhost:{web}/")
            welcome, welcome_img = _poll(page, lambda n, img: img.std() > 5.0, 90.0)
            page.wait_for_timeout(1000)
            welcome, welcome_img = _data_pixels(page.screenshot())
            page.goto(url)
            shown, img = _poll(page, lambda n, img: n >= 300, 120.0)
            (tmp_path / "viewer.png").write_bytes(page.screenshot())
        finally:
            ctx.close()
    assert blank == 0 and float(blank_img.std()) < 1.0
    assert welcome_img.std() > 5.0  # the viewer itself booted (WebGL works)
    assert welcome <= 50, f"welcome screen already holds {welcome} data-coloured pixels"
    assert shown >= 300, f"only {shown} data-coloured pixels; screenshot {tmp_path}/viewer.png"
    changed = float((np.abs(img - welcome_img).max(axis=-1) > 30).mean())
    assert changed > 0.03, f"the page barely differs from the welcome screen ({changed:.3f})"

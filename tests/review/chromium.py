"""Headless Chromium for the review page's tests (no Python browser-driving dependency).

The page reads what to show from its URL hash (``#shape=jawOpen&w=1&view=front&heat=1``),
so one ``chromium --headless --screenshot`` run is one picture and one
``--dump-dom`` run gives the page's state (``data-review-*`` attributes on <html>).
WebGL2 runs on SwiftShader (software GL). Without a browser the tests skip with
a reason, except in CI (CI=true), where that is a failure.
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
         "--enable-unsafe-swiftshader", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run",
         "--disable-default-apps", "--hide-scrollbars", "--force-device-scale-factor=1"]
SIZE = (1200, 700)


def chromium_path():
    """The Chromium binary, or skip (fail in CI) with a reason."""
    for name in ("chromium", "chromium-browser", "/usr/bin/chromium"):
        found = shutil.which(name)
        if found:
            return found
    message = "Chromium is not installed (apt-get install chromium); the browser tests need it"
    import pytest
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(message)
    pytest.skip(message)


def _run(args, timeout=60):
    with tempfile.TemporaryDirectory(prefix="usdfacekey-chromium-") as profile:
        cmd = [chromium_path(), *FLAGS, f"--user-data-dir={profile}", *args]
        proc = subprocess.run(cmd, capture_output=True, timeout=timeout)
    return proc


def url(page, fragment=""):
    return Path(page).resolve().as_uri() + (f"#{fragment}" if fragment else "")


def dump_dom(page, fragment="", size=SIZE, extra=()):
    """The page's DOM after load (str)."""
    proc = _run([f"--window-size={size[0]},{size[1]}", *extra, "--dump-dom", url(page, fragment)])
    text = proc.stdout.decode("utf-8", "replace")
    assert "<html" in text, f"chromium gave no DOM (exit {proc.returncode}): {proc.stderr[-2000:]!r}"
    return text


def html_attributes(dom):
    """The attributes of the <html> element, ``{name: value}`` (entities decoded)."""
    tag = re.search(r"<html\b([^>]*)>", dom).group(1)
    return {k: html.unescape(v) for k, v in re.findall(r'([\w-]+)="([^"]*)"', tag)}


def page_state(page, fragment="", size=SIZE):
    """``(attributes, layout)``: <html> attributes and the parsed ``data-review-layout``."""
    attrs = html_attributes(dump_dom(page, fragment, size))
    layout = json.loads(attrs["data-review-layout"]) if "data-review-layout" in attrs else None
    return attrs, layout


def screenshot(page, out, fragment="", size=SIZE):
    """Screenshot of the page as an ``(h, w, 3)`` uint8 array (also saved at ``out``)."""
    out = Path(out)
    proc = _run([f"--window-size={size[0]},{size[1]}", f"--screenshot={out}", url(page, fragment)])
    assert out.exists(), f"no screenshot (exit {proc.returncode}): {proc.stderr[-2000:]!r}"
    import matplotlib.image
    img = matplotlib.image.imread(str(out))
    return np.rint(np.asarray(img)[..., :3] * 255).astype(np.uint8)


def crop(img, box):
    """``img`` inside ``box = (x0, y0, x1, y1)`` (CSS px = screenshot px), clipped."""
    h, w = img.shape[:2]
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    return img[max(0, y0):min(h, y1), max(0, x0):min(w, x1)]


def hex_rgb(colours):
    return np.array([[int(c[i:i + 2], 16) for i in (1, 3, 5)] for c in colours], dtype=np.float64)


def legend_match(pixels, colours, tolerance=14.0, lo=0.45, hi=1.05):
    """Per pixel: the index of the legend colour it is (a shaded multiple ``s * c`` with
    ``lo <= s <= hi`` within ``tolerance`` of 255), or -1."""
    p = pixels.reshape(-1, 3).astype(np.float64)
    c = hex_rgb(colours)
    s = (p @ c.T) / np.maximum((c * c).sum(axis=1), 1e-9)          # (k, colours)
    residual = np.linalg.norm(p[:, None, :] - s[:, :, None] * c[None], axis=2)
    residual[(s < lo) | (s > hi)] = np.inf
    best = residual.argmin(axis=1)
    ok = residual[np.arange(len(p)), best] <= tolerance
    return np.where(ok, best, -1)

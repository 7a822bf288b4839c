"""The review page in a real headless Chromium (WebGL2 on SwiftShader): pixels, not promises.

One page (the sample target's generated layer, its plain transfer as a compare
layer, the source from the provenance) is opened with URL fragments that set
weights, view and heat map; screenshots are compared in the areas where the
mouth and the left eye are drawn (the page reports the screen positions of
probe points in ``data-review-layout``).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from chromium import crop, dump_dom, html_attributes, legend_match, page_state, screenshot
from usd_helpers import copy_samples

from usdfacekey.cli.main import main
from usdfacekey.review.viewer import HEAT_COLORS
from usdfacekey.usdio.read import read_character

BACKGROUND = np.array([29, 32, 37])
#: Two panes on a canvas of fixed size (``--dump-dom`` gets a shorter viewport than
#: ``--screenshot`` for the same window size: a fixed canvas keeps one layout).
PANES = "panes=layer,compare1&canvas=640x540"


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("review_browser")
    src, tgt = copy_samples(tmp)
    keys, plain = tmp / "keys.usda", tmp / "plain.usda"
    assert main(["generate", str(src), str(tgt), "-o", str(keys)]) == 0
    assert main(["generate", str(src), str(tgt), "-o", str(plain), "--method", "transfer"]) == 0
    out = tmp / "review.html"
    assert main(["view", str(keys), "--compare", str(plain), "-o", str(out)]) == 0
    char = read_character(str(keys))
    return tmp, out, char


def _movers(char, name, count=12):
    """Indices of the points a shape moves most."""
    length = np.linalg.norm(char.shape(name).offsets, axis=1)
    return np.argsort(-length, kind="stable")[:count]


def _box(points, pad=12):
    p = np.array([q for q in points if q is not None])
    return (p[:, 0].min() - pad, p[:, 1].min() - pad, p[:, 0].max() + pad, p[:, 1].max() + pad)


def _drawn(img):
    return np.abs(img.astype(int) - BACKGROUND).max(axis=-1) > 6


def _change(a, b, box):
    return float(np.abs(crop(a, box).astype(int) - crop(b, box).astype(int)).mean())


@pytest.fixture(scope="module")
def areas(page):
    """Screen boxes (layer pane, front view) of the mouth and of the left eye: where the points
    jawOpen (eyeBlinkLeft) moves most are drawn, at weight 0 and at weight 1."""
    _, out, char = page
    boxes = {}
    for key, shape in (("mouth", "jawOpen"), ("eye", "eyeBlinkLeft")):
        probe = ",".join(str(i) for i in _movers(char, shape))
        pts = []
        for w in (0, 1):
            attrs, layout = page_state(out, f"shape={shape}&w={w}&view=front&{PANES}&probe={probe}")
            assert attrs["data-review-ready"] == "1", attrs
            assert attrs["data-review-errors"] == "0", attrs
            pts += layout["points"]["layer"]
        boxes[key] = _box(pts)
    boxes["pane"] = next(p for p in layout["panes"] if p["key"] == "layer")
    return boxes


def test_ready_without_errors_and_api_present(page):
    _, out, _ = page
    dom = dump_dom(out, f"shape=jawOpen&w=1&view=side&{PANES}")
    attrs = html_attributes(dom)
    assert attrs["data-review-ready"] == "1"
    assert attrs["data-review-errors"] == "0"
    assert re.search(r'<div id="review-errors" hidden="?"?>\s*</div>', dom)
    assert "window.review = api" in dom and "window.__reviewReady = true" in dom
    # the shape list is grouped and lists every shape of the layer
    for group in ("brow", "eye", "jaw", "mouth"):
        assert f'data-group="{group}"' in dom
    assert dom.count('class="shape') >= 28


def test_mesh_is_drawn_in_its_pane(page, areas, tmp_path):
    _, out, _ = page
    img = screenshot(out, tmp_path / "rest.png", f"view=front&{PANES}")
    pane = areas["pane"]
    inside = _drawn(crop(img, (pane["x"], pane["y"], pane["x"] + pane["w"], pane["y"] + pane["h"])))
    assert inside.mean() > 0.2, f"only {inside.mean():.1%} of the pane is drawn"
    centre = crop(img, (pane["x"] + pane["w"] * 0.4, pane["h"] * 0.4, pane["x"] + pane["w"] * 0.6,
                        pane["h"] * 0.6))
    assert _drawn(centre).mean() > 0.95
    # the face is shaded, not flat: many distinct grey levels
    assert len(np.unique(crop(img, areas["mouth"]).reshape(-1, 3), axis=0)) > 30


def test_jaw_open_moves_the_mouth_and_a_blink_the_eye(page, areas, tmp_path):
    _, out, _ = page
    rest = screenshot(out, tmp_path / "w0.png", f"shape=jawOpen&w=0&view=front&{PANES}")
    jaw = screenshot(out, tmp_path / "jaw.png", f"shape=jawOpen&w=1&view=front&{PANES}")
    blink = screenshot(out, tmp_path / "blink.png", f"shape=eyeBlinkLeft&w=1&view=front&{PANES}")
    mouth, eye = areas["mouth"], areas["eye"]
    assert _change(rest, jaw, mouth) > 10, "jawOpen at weight 1 does not change the mouth area"
    assert _change(rest, jaw, mouth) > 3 * _change(rest, jaw, eye)
    assert _change(rest, blink, eye) > 1.5, "eyeBlinkLeft at weight 1 does not change the eye area"
    assert _change(rest, blink, eye) > 3 * _change(rest, blink, mouth)


def test_heat_map_uses_the_legend_colours(page, areas, tmp_path):
    _, out, _ = page
    fragment = f"shape=mouthStretchLeft&w=1&view=front&heat=1&ref=compare1&{PANES}"
    attrs, layout = page_state(out, fragment)
    assert layout["heatShown"] and layout["heat"]["peak"] > 0
    img = screenshot(out, tmp_path / "heat.png", fragment)
    pane = {p["key"]: p for p in layout["panes"]}
    lay, ref = (crop(img, (p["x"] + 2, p["y"] + 24, p["x"] + p["w"] - 2, p["y"] + p["h"]))
                for p in (pane["layer"], pane["compare1"]))
    face = lay[_drawn(lay)]
    match = legend_match(face, HEAT_COLORS)
    assert (match >= 0).mean() > 0.9, f"only {(match >= 0).mean():.1%} of the face is in legend colours"
    assert len(set(match[match >= 0].tolist())) >= 2       # more than one bin: a real difference map
    # the reference pane keeps its skin shading
    ref_face = ref[_drawn(ref)]
    assert (legend_match(ref_face, HEAT_COLORS) >= 0).mean() < 0.2
    # the legend in the page shows those colours
    dom = dump_dom(out, fragment)
    for colour in HEAT_COLORS:
        assert colour in dom


def test_without_webgl2_the_page_says_so(page):
    _, out, _ = page
    from chromium import SIZE
    dom = dump_dom(out, "", SIZE, extra=["--disable-3d-apis"])
    attrs = html_attributes(dom)
    assert attrs["data-review-ready"] == "no-webgl2"
    assert re.search(r'<div id="nogl">\s*This review page needs WebGL2', dom)


def test_js_api_drives_the_page(page, tmp_path):
    """window.review called by a script appended to a copy of the page."""
    _, out, _ = page
    text = out.read_text(encoding="utf-8")
    script = ("<script>review.setWeights({jawOpen: 0.5, eyeBlinkLeft: 1}); review.setView('side');"
              "review.showHeatmap(true, 'compare1'); review.select('jawOpen'); review.render();"
              "document.title = 'STATE' + JSON.stringify(review.state());</script></body>")
    copy = tmp_path / "api.html"
    copy.write_text(text.replace("</body>", script), encoding="utf-8")
    dom = dump_dom(copy)
    import html as html_mod
    import json
    state = json.loads(html_mod.unescape(re.search(r"<title>STATE(.*?)</title>", dom).group(1)))
    assert state["weights"] == {"jawOpen": 0.5, "eyeBlinkLeft": 1}
    assert state["heat"] is True and state["heatRef"] == "compare1"
    assert abs(state["yaw"] + np.pi / 2) < 1e-9 and state["selected"] == "jawOpen"
    assert state["errors"] == []
    assert html_attributes(dom)["data-review-errors"] == "0"


def test_a_bad_url_hash_is_reported_and_the_page_still_works(page):
    _, out, _ = page
    dom = dump_dom(out, "shape=noSuchShape&w=1&view=side")
    attrs = html_attributes(dom)
    assert attrs["data-review-ready"] == "1"
    assert attrs["data-review-errors"] == "1"
    assert re.search(r'<div id="review-errors">[^<]*no shape noSuchShape', dom)


def test_inbetweens_follow_usdskel_in_the_page(page, tmp_path):
    """mouthPucker has an inbetween 'half' at 0.5: weight 0.5 gives it, 0.75 is midway to the full
    shape, 0.25 midway from the neutral (points as the page deforms them, vs the layer's USD)."""
    import json
    _, out, char = page
    weights = (0.25, 0.5, 0.75, 1.0)
    calls = ";".join(f"review.setWeights({{mouthPucker: {w}}}); r.push(review.points('layer'))"
                     for w in weights)
    script = (f"<script>var r = []; {calls}; document.body.setAttribute('data-points', "
              f"JSON.stringify(r));</script></body>")
    copy = tmp_path / "inbetween.html"
    copy.write_text(out.read_text(encoding="utf-8").replace("</body>", script), encoding="utf-8")
    dom = dump_dom(copy)
    import html as html_mod
    got = json.loads(html_mod.unescape(re.search(r'data-points="([^"]*)"', dom).group(1)))
    mm = 1000 * char.meters_per_unit
    shape = char.shape("mouthPucker")
    (ib,) = shape.inbetweens
    assert ib.weight == 0.5
    rest, half, full = char.points * mm, ib.offsets * mm, shape.offsets * mm
    expected = {0.25: rest + 0.5 * half, 0.5: rest + half, 0.75: rest + 0.5 * (half + full),
                1.0: rest + full}
    tol = 1e-3 * max(np.abs(full).max(), 1.0)
    for w, pts in zip(weights, got):
        assert np.abs(np.asarray(pts).reshape(-1, 3) - expected[w]).max() < tol, w
    # the inbetween is not the straight line: 0.5 differs from half the full shape
    assert np.abs(half - 0.5 * full).max() > 100 * tol

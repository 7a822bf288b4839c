"""Contacts on the real pair ICT -> MakeHuman (issue 11's goals), blinks held out.

Figures as ``usdfacekey evaluate`` prints them (``report["contacts"]``): the
lid gap (>= 0) of the generated blinks within 0.5 mm of the artist's, the lip
opening of jawOpen + mouthClose, mouthPress* and mouthRoll* within 1.0 mm, no
held-out shape more than 5% worse in RMS than without contacts, no crossing
beyond the source's, training shapes exact.
"""

from __future__ import annotations

import pytest
from shared_data import data_path

from usdfacekey.jobs.evaluate import evaluate_pair, load_pair

TRAIN6 = ["browInnerUp", "jawOpen", "mouthFunnel", "mouthPucker", "mouthSmileLeft", "mouthSmileRight"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    pair = load_pair(str(data_path("ict_source.usdc")), str(data_path("makehuman_head.usdc")),
                     str(data_path("markers_ict_makehuman.json")),
                     cache_path=str(tmp_path_factory.mktemp("corr") / "corr.npz"))
    return evaluate_pair(pair, TRAIN6, "mapped-nocontacts")[0]


def test_features_found_from_the_markers(report):
    for side in ("source", "target"):
        assert all(f["found"] and f["origin"] == "markers" for f in report["contacts"]["features"][side].values())


def test_goals(report):
    checks = report["contacts"]["checks"]
    for label, goal in (("eyeBlinkLeft", 0.5), ("eyeBlinkRight", 0.5), ("jawOpen+mouthClose", 1.0),
                        ("mouthPressLeft", 1.0), ("mouthPressRight", 1.0), ("mouthRollUpper", 1.0),
                        ("mouthRollLower", 1.0)):
        entry = checks[label]
        assert abs(entry["mapped"]["figure"] - entry["artist"]["figure"]) <= goal, (label, entry)
    # Without contacts the blinks stay open and jawOpen + mouthClose gapes (what the step fixes).
    assert checks["eyeBlinkLeft"]["mapped-nocontacts"]["figure"] > 1.0
    assert checks["jawOpen+mouthClose"]["mapped-nocontacts"]["figure"] > 3.0


def test_no_shape_worse_and_no_new_crossings(report):
    with_, without = report["methods"]["mapped"], report["methods"]["mapped-nocontacts"]
    for shape in report["held_out"]:
        assert with_["shapes"][shape]["rms"] <= 1.05 * without["shapes"][shape]["rms"], shape
    assert with_["summary"]["rms"] < without["summary"]["rms"]
    excess = report["contacts"]["excess_crossings"]
    assert excess["mapped"] == 0 < excess["mapped-nocontacts"]
    assert report["training_exact"]

"""Confidence and sparsity of what ``generate`` writes (issue 15), on the sample characters."""

from __future__ import annotations

import numpy as np
from usd_helpers import copy_samples

from usdfacekey import pipeline
from usdfacekey.cli.inspect import describe
from usdfacekey.usdio.read import read_character


def test_every_generated_shape_carries_its_confidence_and_is_sparse(tmp_path):
    src, tgt = copy_samples(tmp_path)
    out = tmp_path / "keys.usda"
    result = pipeline.generate_file(src, tgt, out, shapes=["mouthLeft", "mouthPucker", "mouthStretchLeft"])
    summary = result.summary
    assert set(summary["confidence"]) == set(summary["generated"])
    info = describe(str(out))
    shown = {s["name"]: s for s in info["shapes"] if s["name"] in summary["generated"]}
    for name, c in summary["confidence"].items():
        assert c["label"] in ("better", "level", "fallback")
        assert shown[name]["confidence"] == c["label"]
        assert abs(shown[name]["predicted_ratio"] - c["predicted_ratio"]) < 1e-4
        assert (c["label"] == "fallback") == (c["predicted_ratio"] > 1.0)
    layer = read_character(str(out))
    for name in summary["generated"]:
        moving = np.linalg.norm(layer.shape(name).offsets, axis=1) > 0
        assert moving.sum() < 0.5 * layer.point_count      # local: most points are not written
    # Plain transfer learns nothing, so it claims nothing.
    plain = pipeline.generate_file(src, tgt, tmp_path / "plain.usda", method="transfer", shapes=["mouthLeft"])
    assert plain.summary["confidence"] == {}

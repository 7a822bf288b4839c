"""Hand weights (issue 16): the regions a shape's weights leave out get automatic weights
(not none); weights outside [0, 1] are located errors; --method transfer warns that it ignores them."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import make_corpus  # noqa: E402
from usd_helpers import generated_shape_spec  # noqa: E402

from usdfacekey import pipeline  # noqa: E402
from usdfacekey.errors import Diagnostics, UsdFaceKeyError  # noqa: E402


def _weights_of(result, name):
    return json.loads(generated_shape_spec(result.layer, name).attributes["facekey:regionWeights"].default)


def test_one_region_given_the_others_are_automatic(tmp_path):
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    auto = pipeline.run(src, tgt, str(tmp_path / "a.usda"))
    w = tmp_path / "w.json"
    w.write_text(json.dumps({"blink": {"left": {"jawOpen": 0.5}}}))
    hand = pipeline.run(src, tgt, str(tmp_path / "h.usda"), weights=str(w))
    got, want = _weights_of(hand, "blink"), _weights_of(auto, "blink")
    assert got["left"] == {"jawOpen": 0.5}
    assert want["right"] and got["right"] == want["right"]          # automatic, not {}
    assert _weights_of(hand, "browUp") == _weights_of(auto, "browUp")


@pytest.mark.parametrize("value, words", [(-0.5, "between 0 and 1"), (1.5, "between 0 and 1"),
                                          (1e308, "between 0 and 1"), ("10" * 200, "not a finite number")])
def test_weights_outside_the_range_are_errors(tmp_path, value, words):
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    w = tmp_path / "w.json"
    number = value if isinstance(value, str) else json.dumps(value)
    w.write_text('{"blink": {"left": {"jawOpen": ' + number + '}}}')
    with pytest.raises(UsdFaceKeyError, match=words) as info:
        pipeline.run(src, tgt, str(tmp_path / "o.usda"), weights=str(w))
    assert info.value.file == str(w) and info.value.code.startswith("weights")


def test_transfer_warns_that_it_ignores_weights(tmp_path):
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    w = tmp_path / "w.json"
    w.write_text(json.dumps({"blink": {"left": {"jawOpen": 0.5}}}))
    diag = Diagnostics()
    result = pipeline.run(src, tgt, str(tmp_path / "o.usda"), method="transfer", weights=str(w), diagnostics=diag)
    assert [x.code for x in diag.warnings] == ["weights.ignored"]
    assert result.summary["warnings"] == 1


def test_authored_normals_on_the_target_are_a_warning(tmp_path):
    """Normals UsdSkel cannot offset (faceVarying) leave the shapes without normalOffsets: a target
    with them is told so, once (per-point normals get normalOffsets: tests/usdio/test_normal_offsets.py)."""
    from pxr import Usd, Vt
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    quiet = pipeline.run(src, tgt, str(tmp_path / "a.usda"), diagnostics=Diagnostics())
    assert "mesh.authored_normals" not in [w.code for w in quiet.warnings]
    stage = Usd.Stage.Open(tgt)
    mesh = make_corpus._mesh(stage)
    mesh.CreateNormalsAttr(Vt.Vec3fArray([(0, 0, 1)] * len(mesh.GetFaceVertexIndicesAttr().Get())))
    mesh.SetNormalsInterpolation("faceVarying")
    stage.GetRootLayer().Save()
    diag = Diagnostics()
    result = pipeline.run(src, tgt, str(tmp_path / "b.usda"), diagnostics=diag)
    assert [w.code for w in diag.warnings].count("mesh.authored_normals") == 1
    assert result.summary["warnings"] == len(diag.warnings)

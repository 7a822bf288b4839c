"""The authored contact override ``facekey:contact:<margin>`` (issue 11): read, checked, shown, used."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from pxr import Sdf, Usd
from usd_helpers import ROOT, copy_samples

from usdfacekey.errors import UsdFaceKeyError
from usdfacekey.jobs.contacts import contacts_summary
from usdfacekey.usdio.contacts import read_contact_overrides
from usdfacekey.usdio.read import read_character


def _author(path, values):
    """Author ``{attribute name: int list}`` on the face mesh of ``path`` (in place)."""
    stage = Usd.Stage.Open(str(path))
    mesh = read_character(stage).mesh_path
    prim = stage.GetPrimAtPath(mesh)
    for name, value in values.items():
        prim.CreateAttribute(name, Sdf.ValueTypeNames.IntArray, custom=False).Set(value)
    stage.GetRootLayer().Save()


def _two_paths(char):
    """Two short vertex paths of the sample mesh that share their ends (a made-up lip line pair)."""
    tri = char.mesh.triangles
    a, b, c = (int(v) for v in tri[len(tri) // 2])
    d = int(tri[len(tri) // 2 + 1][2])
    return [a, b, c], [a, d, c]


def test_override_is_read_and_shown(tmp_path):
    _, tgt = copy_samples(tmp_path)
    upper, lower = _two_paths(read_character(str(tgt)))
    _author(tgt, {"facekey:contact:upperLip": upper, "facekey:contact:lowerLip": lower})
    char = read_character(str(tgt))
    got = read_contact_overrides(char)
    assert set(got) == {"upperLip", "lowerLip"}
    np.testing.assert_array_equal(got["upperLip"], upper)
    summary = contacts_summary(char)
    assert summary["lips"]["found"] and summary["lips"]["origin"] == "override"
    assert summary["lips"]["upper"] == upper
    assert not summary["eyeLeft"]["found"] and "markers" in summary["eyeLeft"]["reason"]


@pytest.mark.parametrize("values, words", [
    ({"facekey:contact:upperLip": [0, 10 ** 7]}, "outside"),
    ({"facekey:contact:upperLip": [3]}, "at least 2"),
    ({"facekey:contact:nose": [1, 2]}, "unknown contact margin"),
])
def test_bad_override_is_one_clear_error(tmp_path, values, words):
    src, tgt = copy_samples(tmp_path)
    _author(tgt, values)
    with pytest.raises(UsdFaceKeyError, match=words):
        read_contact_overrides(read_character(str(tgt)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, "-m", "usdfacekey.cli.main", "generate", str(src), str(tgt), "-o",
                        str(tmp_path / "o.usda")], check=False, capture_output=True, text=True, env=env)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    errors = [line for line in p.stderr.splitlines() if line.startswith("usdfacekey: error:")]
    assert len(errors) == 1 and words in errors[0]


def test_generate_on_the_same_topology_says_why_contacts_are_off(tmp_path):
    """The sample pair shares one mesh: the contact step is off there, and the job says why
    instead of listing the lids and lips it did not look for."""
    src, tgt = copy_samples(tmp_path)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, "-m", "usdfacekey.cli.main", "generate", str(src), str(tgt), "-o",
                        str(tmp_path / "o.usda"), "--json", "--shapes", "mouthLeft"],
                       check=False, capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    contacts = json.loads(p.stdout)["contacts"]
    assert contacts == {"enabled": False, "reason": "same topology: the transfer carries the source's contacts"}
    assert "contacts not carried over" not in p.stderr

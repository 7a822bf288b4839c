"""The codeless schema: shipped, registered on import, in sync with schemas/schema.usda."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from usd_helpers import ROOT

SCHEMA_DIR = ROOT / "usdfacekey" / "schema"


def test_registered_on_import():
    from pxr import Usd

    import usdfacekey  # noqa: F401
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("FaceKeyGeneratedAPI")
    assert definition is not None
    assert set(definition.GetPropertyNames()) == {"facekey:sourceShape", "facekey:method",
                                                  "facekey:regionWeights"}
    assert Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("FaceKeySettingsAPI") is not None


def test_plug_info_has_no_cmake_placeholders():
    info = json.loads("\n".join(line for line in (SCHEMA_DIR / "plugInfo.json").read_text()
                                .splitlines() if not line.startswith("#")))
    plugin = info["Plugins"][0]
    assert plugin["ResourcePath"] == "." and plugin["Root"] == "."
    assert "LibraryPath" not in plugin and plugin["Type"] == "resource"


def test_generated_files_in_sync():
    pytest.importorskip("jinja2", reason="usdGenSchema needs jinja2 (pip install usdfacekey[schema])")
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "gen_schema.py"), "--validate"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr

"""The codeless schema: shipped, registered by ``usdfacekey.usdio`` (what every USD reading or
writing part of usdfacekey imports), visible to plain pxr through ``PXR_PLUGINPATH_NAME`` and
``usdfacekey plugin-path``, in sync with schemas/schema.usda."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from usd_helpers import ROOT

SCHEMA_DIR = ROOT / "usdfacekey" / "schema"


def _fresh(code, env=None):
    import os
    full = dict(os.environ, PYTHONPATH=str(ROOT))
    full.pop("PXR_PLUGINPATH_NAME", None)
    full.update(env or {})
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=full)
    assert p.returncode == 0, p.stderr
    return p.stdout.strip()


FIND = ("from pxr import Usd; print(Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('FaceKeyGeneratedAPI') "
        "is not None)")


def test_registered_by_usdio():
    """Any usdfacekey part that reads or writes USD (they all import usdfacekey.usdio) registers it;
    the bare package import does not load pxr (start-up time of the command line)."""
    assert _fresh("import usdfacekey.usdio; " + FIND) == "True"
    assert _fresh("import usdfacekey.pipeline; " + FIND) == "True"
    assert _fresh("import sys, usdfacekey; print('pxr' in sys.modules)") == "False"


def test_plain_pxr_sees_the_schema_through_plugin_path():
    """With plain ``from pxr import Usd`` the schema is unknown, until PXR_PLUGINPATH_NAME holds
    the folder ``usdfacekey plugin-path`` prints."""
    assert _fresh(FIND) == "False"
    folder = _fresh("from usdfacekey.cli.main import main; main(['plugin-path'])")
    assert SCHEMA_DIR.resolve() == Path(folder).resolve()
    assert _fresh(FIND, {"PXR_PLUGINPATH_NAME": folder}) == "True"


def test_registered_on_import():
    from pxr import Usd

    import usdfacekey.usdio  # noqa: F401
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("FaceKeyGeneratedAPI")
    assert definition is not None
    assert set(definition.GetPropertyNames()) == {"facekey:sourceShape", "facekey:method",
                                                  "facekey:regionWeights", "facekey:confidence",
                                                  "facekey:predictedRatio"}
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

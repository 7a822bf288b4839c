"""The codeless schema shipped in ``usdfacekey/schema`` (generated from ``schemas/schema.usda``)."""

from __future__ import annotations

import os

from pxr import Plug

#: The folder with the generated ``plugInfo.json`` and ``generatedSchema.usda``
#: (``usdfacekey plugin-path`` prints it, for ``PXR_PLUGINPATH_NAME``).
SCHEMA_FOLDER = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "schema")


def register_schema_plugin():
    """Register the schema with USD (idempotent), so that ``FaceKeyGeneratedAPI`` and
    ``FaceKeySettingsAPI`` are known applied API schemas before any stage is opened."""
    Plug.Registry().RegisterPlugins(SCHEMA_FOLDER)

"""``usdfacekey plugin-path``: the folder to add to ``PXR_PLUGINPATH_NAME`` so that any USD
tool (usdview, DCCs, plain ``from pxr import Usd``) knows the FaceKey schemas.

Pure Python: the folder is found next to this package, pxr is not imported.
"""

from __future__ import annotations

import os

from ..errors import EXIT_OK


def schema_folder() -> str:
    """Absolute path of ``usdfacekey/schema`` (``plugInfo.json`` and ``generatedSchema.usda``)."""
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "schema")


def add_parser(subparsers):
    p = subparsers.add_parser("plugin-path", help="print the schema folder to add to PXR_PLUGINPATH_NAME")
    p.add_argument("--export", action="store_true",
                   help="print a shell line: export PXR_PLUGINPATH_NAME=FOLDER${PXR_PLUGINPATH_NAME:+:...}")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    return p


def run(args) -> int:
    folder = schema_folder()
    if args.export:
        print(f'export PXR_PLUGINPATH_NAME="{folder}${{PXR_PLUGINPATH_NAME:+{os.pathsep}$PXR_PLUGINPATH_NAME}}"')
    else:
        print(folder)
    return EXIT_OK

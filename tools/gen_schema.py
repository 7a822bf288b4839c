"""Regenerate (or, with --validate, check) usdfacekey's codeless schema files.

    python tools/gen_schema.py             # schemas/schema.usda -> usdfacekey/schema/
    python tools/gen_schema.py --validate  # exit non-zero if the shipped files are stale

Runs ``python -m pxr.Usd.usdGenSchema`` (needs jinja2) and replaces the CMake
placeholders of the generated plugInfo.json by ``"ResourcePath": "."`` and
``"Root": "."`` with no ``LibraryPath`` (a codeless, resource-only plugin).
"""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCHEMA = os.path.join(ROOT, "schemas", "schema.usda")
OUT = os.path.join(ROOT, "usdfacekey", "schema")


def fix_plug_info(path):
    with open(path, encoding="utf-8") as f:
        text = f.read()
    text = re.sub(r'\n\s*"LibraryPath": "@PLUG_INFO_LIBRARY_PATH@",[ ]*', "", text)
    text = text.replace("@PLUG_INFO_RESOURCE_PATH@", ".").replace("@PLUG_INFO_ROOT@", ".")
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    validate = "--validate" in argv
    cmd = [sys.executable, "-m", "pxr.Usd.usdGenSchema"]
    if validate:
        cmd.append("--validate")
    cmd += [SCHEMA, OUT]
    rc = subprocess.call(cmd, cwd=OUT)
    if rc == 0 and not validate:
        fix_plug_info(os.path.join(OUT, "plugInfo.json"))
    return rc


if __name__ == "__main__":
    sys.exit(main())

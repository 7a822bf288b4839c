"""The ``batch`` manifest: one source, many targets, checked before any work.

A manifest is TOML (``.toml``; ``tomllib`` on Python 3.11+, the ``tomli``
package on 3.9/3.10) or JSON (``.json``, any Python). Relative paths are
relative to the manifest's folder::

    [source]
    path = "characters/ict_source.usdc"
    mesh = "/IctFace/Geom/Face"          # optional, when the stage has several face meshes

    [defaults]                           # optional: every key a target may set
    method = "mapped"                    # mapped | transfer
    weights = "auto"                     # or a WEIGHTS.json
    markers = "markers.json"             # MARKERS.json (different topology)
    region_primvar = "faceRegion"
    format = "usda"                      # usda | usdc (the outputs' format)

    [[targets]]
    path = "characters/hero.usdc"
    name = "hero"                        # optional: output OUTDIR/hero.usda (default: the file's stem)
    markers = "hero_markers.json"        # per-target overrides of the defaults
    mesh = "/Hero/Geom/Face"

    [[targets]]
    glob = "crowd/*.usdc"                # every match is a target (sorted), named by its stem

Per target (and in ``defaults``): ``method``, ``weights``, ``markers``,
``mesh``, ``region_primvar``, ``shapes`` (list of source shape names),
``format``, ``no_payloads`` (bool), ``roles`` (list of ``"MESH=ROLE"``, as
``generate --role``), ``no_collision_guard`` (bool, as ``generate --no-collision-guard``).
Unknown keys, missing files, an empty glob, an unknown method, two targets of one output name are errors (exit 2)
before anything runs.
"""

from __future__ import annotations

import glob as globbing
import json
import os
import sys
from dataclasses import dataclass, field

from ..engine.options import GENERATE_METHODS
from ..errors import UsdFaceKeyError
from ..usdio.character import parse_roles

#: Keys a target (or ``defaults``) may set, with their types.
TARGET_KEYS = {"method": str, "weights": str, "markers": str, "mesh": str, "region_primvar": str,
               "shapes": list, "format": str, "no_payloads": bool, "roles": list, "no_collision_guard": bool}
#: Output formats (the extension of OUTDIR/<name>.<format>).
FORMATS = ("usda", "usdc")


@dataclass(frozen=True)
class TargetSpec:
    """One target of a manifest, every path absolute, defaults applied."""

    name: str
    path: str
    method: str = "mapped"
    weights: str = "auto"
    markers: str | None = None
    mesh: str | None = None
    region_primvar: str | None = None
    shapes: tuple | None = None
    format: str = "usda"
    no_payloads: bool = False
    roles: tuple = ()
    no_collision_guard: bool = False

    def output_name(self) -> str:
        return f"{self.name}.{self.format}"


@dataclass(frozen=True)
class Manifest:
    """A checked manifest: ``source`` (absolute path), its ``source_mesh`` and the ``targets``."""

    file: str
    source: str
    source_mesh: str | None
    targets: tuple = field(default_factory=tuple)


def _error(message, file, code="usage.manifest"):
    return UsdFaceKeyError(f"manifest: {message}", file=file, code=code)


def read_manifest_data(path) -> dict:
    """The raw table of a TOML or JSON manifest (one-line error on a syntax problem)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise UsdFaceKeyError("manifest file does not exist", file=path, code="file.missing")
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext == ".json":
            with open(path, encoding="utf-8") as f:
                data = json.load(f)
        elif ext == ".toml":
            if sys.version_info >= (3, 11):
                import tomllib
            else:   # pragma: no cover - Python 3.9/3.10
                try:
                    import tomli as tomllib
                except ImportError:
                    raise UsdFaceKeyError("a TOML manifest needs the 'tomli' package on Python < 3.11 "
                                          "(pip install tomli), or write the manifest as JSON", file=path,
                                          code="dependency") from None
            with open(path, "rb") as f:
                data = tomllib.load(f)
        else:
            raise _error("the manifest must be a .toml or .json file", path)
    except (ValueError, UnicodeDecodeError) as e:   # json.JSONDecodeError and tomllib.TOMLDecodeError
        raise _error(f"cannot parse ({str(e).splitlines()[0]})", path) from None
    if not isinstance(data, dict):
        raise _error("the top level must be a table/object", path)
    return data


def _options(table, where, file) -> dict:
    """The target keys of ``table`` checked for names and types."""
    out = {}
    for key, value in table.items():
        if key not in TARGET_KEYS:
            raise _error(f"{where}: unknown key '{key}' (known: {', '.join(sorted(TARGET_KEYS))})", file)
        kind = TARGET_KEYS[key]
        if not isinstance(value, kind) or (kind is list and not all(isinstance(v, str) for v in value)):
            raise _error(f"{where}: '{key}' must be {'a list of names' if kind is list else kind.__name__}", file)
        out[key] = value
    if "method" in out and out["method"] not in GENERATE_METHODS:
        raise _error(f"{where}: unknown method '{out['method']}' (use {' or '.join(GENERATE_METHODS)})", file)
    if "format" in out and out["format"] not in FORMATS:
        raise _error(f"{where}: format must be {' or '.join(FORMATS)}", file)
    return out


def _existing(path, base, what, file) -> str:
    full = os.path.normpath(os.path.join(base, os.path.expanduser(path)))
    if not os.path.isfile(full):
        raise _error(f"{what} '{path}' does not exist (paths are relative to the manifest's folder)", file,
                     code="file.missing")
    return full


def load_manifest(path) -> Manifest:
    """Read and check a manifest (see the module docstring); raises ``UsdFaceKeyError`` (exit 2)."""
    path = os.path.abspath(os.fspath(path))
    data = read_manifest_data(path)
    base = os.path.dirname(path)
    unknown = sorted(set(data) - {"source", "defaults", "targets"})
    if unknown:
        raise _error(f"unknown top-level key(s): {', '.join(unknown)} (known: source, defaults, targets)", path)
    source = data.get("source")
    if isinstance(source, str):
        source = {"path": source}
    if not isinstance(source, dict) or not isinstance(source.get("path"), str):
        raise _error("[source] needs a path", path)
    extra = sorted(set(source) - {"path", "mesh"})
    if extra:
        raise _error(f"[source]: unknown key(s) {', '.join(extra)} (known: path, mesh)", path)
    source_path = _existing(source["path"], base, "source", path)
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        raise _error("[defaults] must be a table", path)
    defaults = _options(defaults, "[defaults]", path)
    entries = data.get("targets")
    if not isinstance(entries, list) or not entries:
        raise _error("no targets: add [[targets]] entries with a path or a glob", path)
    targets = []
    for i, entry in enumerate(entries):
        where = f"targets[{i}]"
        if isinstance(entry, str):
            entry = {"path": entry}
        if not isinstance(entry, dict):
            raise _error(f"{where} must be a table", path)
        own = {k: v for k, v in entry.items() if k not in ("path", "glob", "name")}
        options = {**defaults, **_options(own, where, path)}
        if ("path" in entry) == ("glob" in entry):
            raise _error(f"{where} needs exactly one of 'path' or 'glob'", path)
        if "glob" in entry:
            if "name" in entry:
                raise _error(f"{where}: a glob's targets are named by their file stems ('name' not allowed)", path)
            pattern = os.path.join(base, os.path.expanduser(str(entry["glob"])))
            matches = sorted(p for p in globbing.glob(pattern) if os.path.isfile(p))
            if not matches:
                raise _error(f"{where}: glob '{entry['glob']}' matches no file", path, code="file.missing")
            files = [(os.path.splitext(os.path.basename(p))[0], os.path.normpath(p)) for p in matches]
        else:
            full = _existing(str(entry["path"]), base, f"{where} path", path)
            files = [(str(entry.get("name") or os.path.splitext(os.path.basename(full))[0]), full)]
        for key in ("weights", "markers"):
            if key in options and not (key == "weights" and options[key] == "auto"):
                options[key] = _existing(options[key], base, f"{where} {key}", path)
        if "shapes" in options:
            options["shapes"] = tuple(options["shapes"])
        if "roles" in options:
            parse_roles(options["roles"])      # MESH=ROLE items, checked now
            options["roles"] = tuple(options["roles"])
        for name, file in files:
            if not name or name.startswith(".") or os.sep in name or (os.altsep and os.altsep in name):
                raise _error(f"{where}: '{name}' is not a usable output name", path)
            targets.append(TargetSpec(name=name, path=file, **options))
    seen = {}
    for t in targets:
        key = t.name.lower()   # case-insensitive file systems
        if key in seen:
            raise _error(f"two targets write the same output '{t.output_name()}' ({seen[key]} and {t.path}); "
                         f"give one a 'name'", path)
        seen[key] = t.path
        if os.path.samefile(t.path, source_path):
            raise _error(f"target '{t.name}' is the source file", path)
    return Manifest(path, source_path, source.get("mesh"), tuple(targets))

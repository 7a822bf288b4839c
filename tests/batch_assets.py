"""Targets for the batch tests and benchmark: the sample target under smooth warps, manifests."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom, Vt

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_assets"
SOURCE = SAMPLES / "sample_source.usda"
TARGET = SAMPLES / "sample_target.usda"


def warped_copy(src, dst, amount: float, seed: int = 0):
    """``src`` with its face mesh's points under a smooth warp of strength ``amount`` (a new character
    of the same topology; its artist shapes are kept)."""
    stage = Usd.Stage.Open(str(src))
    mesh = next(UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    p = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    c, size = p.mean(axis=0), np.ptp(p, axis=0).max()
    u = (p - c) / size
    phase = np.random.default_rng(seed).uniform(0, np.pi, size=3)
    warped = p + amount * size * np.stack([u[:, 0] * np.sin(2 * u[:, 1] + phase[0]),
                                           0.5 * u[:, 1] * np.cos(2 * u[:, 0] + phase[1]),
                                           0.3 * np.sin(2 * u[:, 0] + phase[2]) * u[:, 2]], axis=1)
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(warped.astype(np.float32)))
    stage.GetRootLayer().Export(str(dst))
    return Path(dst)


def sample_cast(folder, count: int, amount: float = 0.08):
    """``count`` targets in ``folder``: the sample target and warped copies; returns (source, targets)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    source = folder / "source.usda"
    shutil.copyfile(SOURCE, source)
    targets = [folder / "char00.usda"]
    shutil.copyfile(TARGET, targets[0])
    for i in range(1, count):
        targets.append(warped_copy(TARGET, folder / f"char{i:02d}.usda", amount * (1 + i % 4) / 2, seed=i))
    return source, targets


def write_manifest(path, source, targets, defaults=None, fmt="toml"):
    """A manifest at ``path`` naming ``source`` and ``targets`` (dicts or paths), relative to its folder."""
    path = Path(path)
    base = path.parent

    def rel(p):
        return str(Path(p).resolve().relative_to(base.resolve())) if Path(p).is_absolute() else str(p)
    entries = [t if isinstance(t, dict) else {"path": rel(t)} for t in targets]
    data = {"source": {"path": rel(source)}, "targets": entries}
    if defaults:
        data["defaults"] = defaults
    if fmt == "json":
        path.write_text(json.dumps(data, indent=1))
        return path
    lines = ["[source]", f"path = {json.dumps(data['source']['path'])}", ""]
    if defaults:
        lines += ["[defaults]"] + [f"{k} = {json.dumps(v)}" for k, v in defaults.items()] + [""]
    for e in entries:
        lines += ["[[targets]]"] + [f"{k} = {json.dumps(v)}" for k, v in e.items()] + [""]
    path.write_text("\n".join(lines))
    return path

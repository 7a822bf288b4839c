#!/usr/bin/env python
"""Render PNG previews of the ICT -> MakeHuman correspondence and transfers (matplotlib Agg).

``python benchmarks/preview_correspondence.py [-o OUTDIR]`` (default
``<repo>/benchmarks/preview``) writes:

- ``correspondence.png``: deformed source (orange wireframe) over the target
  (grey), front and side, and the target coloured by coverage;
- ``<shape>.png`` for jawOpen, eyeBlinkLeft, mouthSmileLeft, mouthFunnel:
  source shape / transfer / truth, front and side views plus a close-up.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from bench_correspondence import setup, transfer_shapes  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

from usdfacekey.engine.correspondence import compute_correspondence  # noqa: E402
from usdfacekey.engine.mesh import triangle_normals  # noqa: E402

SHAPES = ("jawOpen", "eyeBlinkLeft", "mouthSmileLeft", "mouthFunnel")
VIEWS = {"front": (np.eye(3), None), "side": (np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], float), None)}


def draw(ax, points, triangles, view="front", color=(0.8, 0.8, 0.8), values=None, edges=False,
         box=None, alpha=1.0, cmap="viridis"):
    """Painter's-algorithm orthographic render; ``values`` (m,) colour the triangles."""
    rot = VIEWS[view][0]
    p = points @ rot.T
    tri = p[triangles]
    nrm = triangle_normals(p, triangles)
    front = nrm[:, 2] > -1.0          # draw everything; back faces darker
    order = np.argsort(tri[:, :, 2].mean(axis=1))
    shade = 0.35 + 0.65 * np.clip(np.abs(nrm[:, 2]), 0, 1)
    if values is not None:
        base = plt.get_cmap(cmap)(np.clip(values, 0, 1))[:, :3]
    else:
        base = np.broadcast_to(np.asarray(color, float), (len(triangles), 3))
    col = base * shade[:, None]
    col[nrm[:, 2] < 0] *= 0.5
    order = order[front[order]]
    pc = PolyCollection(tri[order, :, :2], facecolors=np.c_[col[order], np.full(len(order), alpha)],
                        edgecolors=(0, 0, 0, 0.25) if edges else "none", linewidths=0.2)
    ax.add_collection(pc)
    if box is None:
        lo, hi = p[:, :2].min(0), p[:, :2].max(0)
    else:
        lo, hi = box
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", default=str(HERE / "preview"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    src, tgt, smesh, tmesh, markers = setup()
    corr = compute_correspondence(src.points, smesh.triangles, tgt.points, tmesh.triangles, markers)

    fig, axes = plt.subplots(1, 4, figsize=(20, 6))
    for ax, view in zip(axes[:2], ("front", "side")):
        draw(ax, tgt.points, tmesh.triangles, view)
        draw(ax, corr.deformed_source, smesh.triangles, view, color=(1.0, 0.6, 0.2), alpha=0.8,
             box=_box(tgt.points, view))
        ax.set_title(f"deformed source (orange) on target, {view}")
    cover = np.asarray(corr.triangles.sum(axis=1)).ravel()
    draw(axes[2], tgt.points, tmesh.triangles, "side", values=cover, cmap="magma")
    axes[2].set_title("target row weight (coverage + fade), side")
    aligned = corr.similarity.apply(src.points)
    draw(axes[3], tgt.points, tmesh.triangles, "front")
    draw(axes[3], aligned, smesh.triangles, "front", color=(0.3, 0.6, 1.0), alpha=0.6, box=_box(tgt.points, "front"))
    axes[3].plot(*tgt.points[markers.target_indices][:, :2].T, "r.", ms=4)
    axes[3].set_title("aligned source (blue, before fit) + target markers")
    fig.tight_layout()
    fig.savefig(out / "correspondence.png", dpi=90)
    plt.close(fig)

    # Close-up of the mouth / eye in both meshes.
    fig, axes = plt.subplots(1, 2, figsize=(14, 7))
    closeups = [("upperLipInner", 0.35, "mouth close-up\ntarget (grey), deformed source (orange)"),
                ("upperLidLeft", 0.3, "left eye close-up\ntarget (grey), deformed source (orange)")]
    for ax, (marker, half, title) in zip(axes, closeups):
        centre = tgt.points[markers.target_indices[list(markers.names).index(marker)]]
        box = (centre[:2] - half, centre[:2] + half)
        draw(ax, tgt.points, tmesh.triangles, "front", edges=True, box=box)
        draw(ax, corr.deformed_source, smesh.triangles, "front", color=(1.0, 0.6, 0.2), alpha=0.5,
             edges=True, box=box)
        ax.set_title(title, fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97))      # room for the two-line titles (they were cut)
    fig.savefig(out / "closeups.png", dpi=90)
    plt.close(fig)

    result = transfer_shapes(corr, src, smesh, tmesh, list(SHAPES))
    for i, name in enumerate(SHAPES):
        fig, axes = plt.subplots(3, 3, figsize=(15, 15))
        focus = {"jawOpen": "upperLipInner", "mouthSmileLeft": "mouthCornerLeft",
                 "mouthFunnel": "upperLipInner", "eyeBlinkLeft": "upperLidLeft"}[name]
        for col, (title, pts, tris, center) in enumerate((
                ("source", src.points + src.shapes[name], smesh.triangles,
                 src.points[markers.source_indices[list(markers.names).index(focus)]]),
                ("transfer", tgt.points + result[i], tmesh.triangles,
                 tgt.points[markers.target_indices[list(markers.names).index(focus)]]),
                ("truth", tgt.points + tgt.shapes[name], tmesh.triangles,
                 tgt.points[markers.target_indices[list(markers.names).index(focus)]]))):
            rest = src.points if col == 0 else tgt.points
            motion = np.linalg.norm((pts - rest)[tris].mean(axis=1), axis=1)
            scale = np.percentile(np.linalg.norm(src.shapes[name] if col == 0 else tgt.shapes[name], axis=1), 99.5)
            draw(axes[0, col], pts, tris, "front", values=motion / max(scale, 1e-12), cmap="plasma")
            axes[0, col].set_title(f"{name}: {title} (front, colour = |offset|)")
            draw(axes[1, col], pts, tris, "side")
            axes[1, col].set_title(f"{title} (side)")
            half = 0.12 * np.ptp(rest[:, 1])
            view = "side" if name in ("jawOpen", "mouthFunnel") else "front"
            c = (center @ VIEWS[view][0].T)[:2]
            draw(axes[2, col], pts, tris, view, edges=True, box=(c - half, c + half))
            axes[2, col].set_title(f"{title} close-up ({view})")
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=70)
        plt.close(fig)
    print(f"wrote previews to {out}")


def _box(points, view):
    p = points @ VIEWS[view][0].T
    return p[:, :2].min(0), p[:, :2].max(0)


if __name__ == "__main__":
    main()

#!/usr/bin/env python
"""Render PNG previews of `generate` ICT -> MakeHuman: transfer / mapped / truth (matplotlib Agg).

``python benchmarks/preview_topology.py [-o OUTDIR]`` (default
``<repo>/benchmarks/preview``) runs the pipeline for both methods (the
correspondence is cached in OUTDIR) and writes ``topology_<shape>.png``:
front view and a close-up of the target with the transfer, the
mapped shape and the truth of ``makehuman_head.usdc`` (target columns coloured by
offset length on one scale), next to the ICT source shape (its own scale).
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
from preview_correspondence import draw  # noqa: E402

from usdfacekey import pipeline  # noqa: E402
from usdfacekey.usdio.read import read_character  # noqa: E402

DATA = (HERE.parent / ".." / "shared" / "data").resolve()
SHAPES = ("mouthLeft", "mouthClose", "eyeLookDownLeft", "jawLeft", "cheekPuff", "mouthRollUpper")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", default=str(HERE / "preview"))
    ap.add_argument("--shapes", default=",".join(SHAPES))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    for method in ("transfer", "mapped"):
        path = out / f"topology_{method}.usdc"
        pipeline.generate_file(DATA / "ict_source.usdc", DATA / "makehuman_head_train.usdc", path,
                               method=method, markers=DATA / "markers_ict_makehuman.json",
                               cache=out / "topology.facekey-corr.npz")
        written[method] = read_character(str(path))
    truth = read_character(str(DATA / "makehuman_head.usdc"))
    source = read_character(str(DATA / "ict_source.usdc"), read_regions=False)
    tris = truth.mesh.triangles
    rest = truth.points
    for name in args.shapes.split(","):
        cols = [("transfer", written["transfer"].shape(name).offsets),
                ("mapped", written["mapped"].shape(name).offsets),
                ("truth", truth.shape(name).offsets)]
        top = max(np.linalg.norm(d, axis=1).max() for _, d in cols)
        fig, axes = plt.subplots(2, 4, figsize=(16, 8))
        sd = source.shape(name).offsets
        s_pts, s_tris = source.points, source.mesh.triangles
        s_vals = np.linalg.norm(sd, axis=1)[s_tris].mean(axis=1) / max(np.linalg.norm(sd, axis=1).max(), 1e-12)
        s_lo, s_hi = s_pts[:, :2].min(0), s_pts[:, :2].max(0)
        s_c = s_pts[:, :2].mean(0)
        s_box = (np.array([s_c[0] - 0.35 * (s_hi[0] - s_lo[0]), s_lo[1] + 0.15 * (s_hi[1] - s_lo[1])]),
                 np.array([s_c[0] + 0.35 * (s_hi[0] - s_lo[0]), s_lo[1] + 0.75 * (s_hi[1] - s_lo[1])]))
        draw(axes[0, 0], s_pts + sd, s_tris, "front", values=s_vals)
        draw(axes[1, 0], s_pts + sd, s_tris, "front", values=s_vals, edges=True, box=s_box)
        axes[0, 0].set_title(f"{name}: ICT source")
        lo, hi = rest[:, :2].min(0), rest[:, :2].max(0)
        centre = rest[:, :2].mean(0)
        box = (np.array([centre[0] - 0.35 * (hi[0] - lo[0]), lo[1] + 0.25 * (hi[1] - lo[1])]),
               np.array([centre[0] + 0.35 * (hi[0] - lo[0]), lo[1] + 0.75 * (hi[1] - lo[1])]))
        for j, (label, d) in enumerate(cols):
            pts = rest + d
            vals = np.linalg.norm(d, axis=1)[tris].mean(axis=1) / max(top, 1e-12)
            draw(axes[0, j + 1], pts, tris, "front", values=vals)
            draw(axes[1, j + 1], pts, tris, "front", values=vals, edges=True, box=box)
            axes[0, j + 1].set_title(f"{name}: {label}")
        fig.tight_layout()
        fig.savefig(out / f"topology_{name}.png", dpi=80)
        plt.close(fig)
        print(out / f"topology_{name}.png")


if __name__ == "__main__":
    main()

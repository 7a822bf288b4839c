"""The ``regions`` job: automatic face regions of a target, as a new USD layer.

The plain transfer of every source shape (same or different topology, through
``jobs.prepare``) is segmented by a registered segmenter (``usdfacekey.regions``);
the layer holds the ``faceRegion`` primvar (indexed token, uniform) over the
target, sublayered by relative path, stage metadata copied, written atomically.
"""

from __future__ import annotations

import os

import numpy as np

from .. import __version__
from ..engine.method import plain_transfer
from ..engine.transfer import TransferSolver
from ..errors import UsdFaceKeyError
from ..regions import DEFAULT_COUNT, DEFAULT_SEGMENTER, segmenter
from ..regions.segmentation import Segmentation
from ..usdio.write import author_regions_layer, check_output_path, save_layer
from .generate import input_record
from .prepare import PreparedPair, prepare_pair


def segment_pair(pair: PreparedPair, solver: TransferSolver | None = None, count=None,
                 algorithm=DEFAULT_SEGMENTER) -> Segmentation:
    """Segment ``pair.target`` under the plain transfer of every source shape, with the
    segmenter registered as ``algorithm`` (``usdfacekey.regions.SEGMENTERS``)."""
    segment = segmenter(algorithm)
    if solver is None:
        solver = TransferSolver(pair.target.points, pair.target.mesh.triangles)
    src = pair.source
    offsets = np.stack([pair.to_target(s.offsets) for s in src.shapes])
    transfer, _ = plain_transfer(solver, pair.source_points, src.mesh.triangles, offsets,
                                 **pair.engine_correspondence)
    if pair.corr is not None:
        transfer = pair.corr.fade_uncovered(transfer)
    tgt = pair.target
    tris = tgt.mesh.triangles
    count = DEFAULT_COUNT if count is None else int(count)
    seg = segment(tgt.points, tris, tgt.mesh.triangle_face, tgt.face_count, transfer, src.shape_names, count)
    seg.info["algorithm"] = algorithm
    return seg


def regions_file(source, target, output_path, markers=None, count=None, primvar="faceRegion",
                 diagnostics=None, progress=None, cache_path=None, algorithm=DEFAULT_SEGMENTER) -> dict:
    """Read, segment, write the regions layer atomically; returns a summary."""
    check_output_path(output_path)
    for p in (source, target):
        if os.path.exists(p) and os.path.exists(output_path) and os.path.samefile(p, output_path):
            raise UsdFaceKeyError("output path is an input file; choose another output",
                                  file=output_path, code="output")
    pair = prepare_pair(source, target, markers=markers, cache_path=cache_path, diagnostics=diagnostics,
                        progress=progress, read_target_regions=False)
    if progress:
        progress(f"segmenting {pair.target.face_count} faces by {len(pair.source.shapes)} transferred shapes")
    seg = segment_pair(pair, None, count, algorithm)
    inputs = {"source": input_record(pair.source, output_path, pair.source.content_hash),
              "target": input_record(pair.target, output_path, pair.target.content_hash)}
    if markers:
        inputs["markers"] = input_record(markers, output_path)
    provenance = {"tool": "usdfacekey", "version": __version__, "command": "regions",
                  "count": seg.info["count"], "algorithm": algorithm, "primvar": primvar, "inputs": inputs,
                  "regions": list(seg.region_names)}
    layer = author_regions_layer(pair.target, seg.face_regions, seg.region_names, output_path, primvar, provenance)
    save_layer(layer, output_path)
    return {"output": os.fspath(output_path), "regions": seg.counts(), "primvar": primvar,
            "faces": int(pair.target.face_count), "count": seg.info["count"]}

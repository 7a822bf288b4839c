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
from ..regions import DEFAULT_COUNT, DEFAULT_SEGMENTER, segmenter
from ..regions.segmentation import Segmentation
from ..usdio.safety import guard_output
from ..usdio.write import author_regions_layer, save_layer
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
                 diagnostics=None, progress=None, cache_path=None, algorithm=DEFAULT_SEGMENTER,
                 force=False, target_mesh=None, source_mesh=None, load_payloads=True) -> dict:
    """Read, segment, write the regions layer atomically; returns a summary.

    The output follows ``generate``'s rules (``usdio.safety.guard_output``): never an input or a
    layer the inputs use, a hand-made file or a symbolic link only with ``force``.
    """
    inputs = [p for p in (source, target, markers) if isinstance(p, (str, os.PathLike))]
    guard_output(output_path, inputs, force=force, existing=False)
    pair = prepare_pair(source, target, markers=markers, cache_path=cache_path, diagnostics=diagnostics,
                        progress=progress, read_target_regions=False, target_mesh=target_mesh,
                        source_mesh=source_mesh, load_payloads=load_payloads)
    stages = [pair.source.stage, pair.target.stage]
    write_path = guard_output(output_path, inputs, stages, force=force)
    if progress:
        progress(f"segmenting {pair.target.face_count} faces by {len(pair.source.shapes)} transferred shapes")
    seg = segment_pair(pair, None, count, algorithm)
    records = {"source": input_record(pair.source, output_path, pair.source.content_hash),
               "target": input_record(pair.target, output_path, pair.target.content_hash)}
    if markers and isinstance(markers, (str, os.PathLike)):
        records["markers"] = input_record(markers, output_path)
    provenance = {"tool": "usdfacekey", "version": __version__, "command": "regions",
                  "count": seg.info["count"], "algorithm": algorithm, "primvar": primvar, "inputs": records,
                  "regions": list(seg.region_names)}
    layer = author_regions_layer(pair.target, seg.face_regions, seg.region_names, output_path, primvar, provenance)
    write_path = guard_output(output_path, inputs, stages, force=force)   # again: it may have appeared
    save_layer(layer, write_path)
    return {"output": os.fspath(output_path), "regions": seg.counts(), "primvar": primvar,
            "faces": int(pair.target.face_count), "count": seg.info["count"]}

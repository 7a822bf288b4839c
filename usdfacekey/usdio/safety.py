"""Nothing is lost: the rules for the output path of ``generate``.

:func:`guard_output` is called before any work and again just before the
layer is saved. It refuses

- an output path that is one of the inputs, or any layer the input stages
  use (their sublayers, references and payloads), even with ``force``;
- a missing or unwritable destination folder, a directory at the path, an
  extension other than .usda/.usdc/.usd;
- a symbolic link at the output path, unless ``force`` (then the link is
  followed and its target is replaced, atomically, the link itself kept);
- an existing file that usdfacekey did not write (no ``usdfacekey``
  provenance in its customLayerData), unless ``force``. A layer that
  usdfacekey wrote is replaced, so reruns just work.

The write itself (:func:`usdfacekey.usdio.write.save_layer`) goes to a
temporary file in the destination folder and is renamed into place only when
complete; on any failure or interrupt the temporary file is removed and the
previous output is left as it was.
"""

from __future__ import annotations

import os

from ..errors import UsdFaceKeyError
from .provenance import read_provenance
from .write import check_output_path, layer_dependencies


def written_by_usdfacekey(path) -> bool:
    """True when ``path`` is a USD layer whose customLayerData carries usdfacekey provenance.

    Only the layer's metadata is read (no composition, nothing loaded); any unreadable file is "not ours".
    """
    return read_provenance(path) is not None


def _real(path):
    return os.path.realpath(os.path.abspath(os.fspath(path)))


def input_layer_paths(inputs=(), stages=()):
    """Real paths of the input files and of every layer their stages use."""
    paths = set()
    for p in inputs:
        if p is not None and isinstance(p, (str, os.PathLike)):
            paths.add(_real(p))
    for stage in stages:
        if stage is None:
            continue
        for layer in stage.GetUsedLayers():
            if layer.realPath:
                paths.add(_real(layer.realPath))
            # Also what the layer names but the stage did not load (payloads under
            # --no-payloads, unresolved references): never overwrite those either.
            try:
                for asset in layer.GetCompositionAssetDependencies():
                    resolved = layer.ComputeAbsolutePath(asset)
                    if resolved and not resolved.startswith("anon:"):
                        paths.add(_real(resolved))
            except Exception:  # noqa: BLE001 - best effort on exotic layers
                pass
    return paths


def guard_output(output, inputs=(), stages=(), force=False, existing=True) -> str:
    """Check the output path; return the path to write (a symlink's target with ``force``).

    ``existing=False`` leaves out the check of a file already at the path (for
    an early call made before the input stages, whose layers may include it,
    are open).

    Raises
    ------
    UsdFaceKeyError
        With code ``"output"`` and a message that says what to do.
    """
    output = os.fspath(output)
    check_output_path(output)
    used = input_layer_paths(inputs, stages)
    real = _real(output)
    if real in used or _real(os.path.abspath(output)) in used:
        raise UsdFaceKeyError("output path is one of the inputs (or a layer they use); refusing "
                              "to overwrite an input, choose another output", file=output,
                              code="output")
    write_path = output
    if os.path.islink(output):
        if not force:
            raise UsdFaceKeyError(f"output path is a symbolic link (to {os.readlink(output)}); "
                                  f"refusing to write through it without --force", file=output,
                                  code="output")
        write_path = real
        check_output_path(write_path)
    if os.path.lexists(write_path) and not os.path.isfile(write_path):
        raise UsdFaceKeyError("output path exists and is not a regular file", file=output,
                              code="output")
    if existing and os.path.isfile(write_path) and not force \
            and not written_by_usdfacekey(write_path):
        raise UsdFaceKeyError("output file exists and was not written by usdfacekey (no usdfacekey "
                              "provenance in its customLayerData); refusing to replace it without "
                              "--force", file=output, code="output")
    return write_path


def guard_layer_output(layer, output, force=False) -> str:
    """``guard_output`` for a layer about to be saved at ``output`` (the Python API's
    ``pipeline.save_layer``): the layers it sublayers are its inputs (refused as the output,
    even with ``force``), and they must exist relative to ``output`` (the relative sublayer
    path was made for the ``output_path`` given to ``generate``)."""
    output = os.fspath(output)
    check_output_path(output)
    deps, missing = layer_dependencies(layer, os.path.dirname(os.path.abspath(output)))
    write_path = guard_output(output, sorted(deps), (), force=force)
    if missing:
        raise UsdFaceKeyError(f"the layer sublayers {missing[0]}, which does not exist relative to this "
                              f"output; save it at the output_path given to generate (or pass that path "
                              f"as output_path)", file=output, code="output")
    return write_path

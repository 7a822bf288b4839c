"""The whole job as a Python API, for pipeline hooks (the public facade).

    >>> import usdfacekey.pipeline as fk
    >>> layer = fk.generate("source.usda", "target.usda", output_path="out.usda")
    >>> fk.save_layer(layer, "out.usda")          # atomic: temp file + rename

or in one step, with a summary: ``fk.generate_file(source, target, "out.usda")``.

Inputs may be paths or ``Usd.Stage`` objects (a stage must have been
opened from a file: the output sublayers it by path). Inputs are only read,
never saved. Sublayers, references and payloads of the inputs are followed
as USD composes them.

Different topologies: markers (``--markers`` JSON, or ``facekey:marker*`` on
the target mesh) drive ``usdfacekey.engine.correspondence``; the
correspondence is cached beside the output (``OUT.facekey-corr.npz``, keyed
by its content key).

The work itself lives in ``usdfacekey.jobs`` (``prepare``, ``generate``,
``evaluate``, ``regions``); this module keeps the names hooks import.
"""

from __future__ import annotations

from .jobs.cache import CACHE_SUFFIX, correspondence_cache_path
from .jobs.generate import GenerateResult, expression_key, generate_file, run
from .jobs.prepare import PreparedPair, prepare_pair, same_topology
from .usdio.markers import MarkerPairs
from .usdio.markers import read_markers_json as load_markers
from .usdio.safety import guard_layer_output
from .usdio.weights import load_weights
from .usdio.write import save_layer as write_layer

__all__ = ["generate", "generate_file", "run", "save_layer", "GenerateResult", "load_weights",
           "load_markers", "MarkerPairs", "prepare_pair", "PreparedPair", "same_topology",
           "correspondence_cache_path", "CACHE_SUFFIX", "expression_key"]


def save_layer(layer, path, force=False):
    """Save a layer from :func:`generate` at ``path`` under ``generate``'s output rules
    (``usdio.safety``): never over a layer it sublayers (an input), never over a file
    usdfacekey did not write or through a symbolic link without ``force``, atomically
    (``usdio.write.save_layer``). Returns the path written."""
    write_path = guard_layer_output(layer, path, force=force)
    write_layer(layer, write_path)
    return write_path


def generate(source, target, output_path=None, **kwargs):
    """Run the job and return the new ``Sdf.Layer`` (not saved). See :func:`run` for options."""
    return run(source, target, output_path, **kwargs).layer

"""A correspondence cache is input (issue 16): tampered arrays with the key kept are
recomputed with a warning, never trusted; object arrays are never unpickled; the
sidecar never replaces an input or an unrelated file."""

from __future__ import annotations

import numpy as np
import pytest
from test_generate_topology import write_refined_pair

from usdfacekey import pipeline
from usdfacekey.errors import Diagnostics
from usdfacekey.jobs.cache import load_cached, save_cache
from usdfacekey.jobs.cache_check import cache_problem


@pytest.fixture(scope="module")
def topo(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cache")
    src, _, refined, _, markers, _ = write_refined_pair(folder)
    out = folder / "keys.usda"
    first = pipeline.generate_file(src, refined, out, markers=markers)
    cache = folder / ("keys" + pipeline.CACHE_SUFFIX)
    with np.load(cache, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return folder, src, refined, markers, out, out.read_bytes(), arrays, first


def _tamper(arrays, name, fn):
    a = dict(arrays)
    a[name] = fn(np.array(a[name]))
    return a


TAMPERS = {
    "triangle_indices_shifted": ("triangles_indices", lambda v: v + 10 ** 7),
    "vertex_indices_negative": ("vertices_indices", lambda v: v - 10 ** 6),
    "indptr_past_end": ("triangles_indptr", lambda v: np.concatenate([v[:-1], [v[-1] + 5]])),
    "weights_nan": ("vertices_data", lambda v: np.where(np.arange(len(v)) == 3, np.nan, v)),
    "row_sums_past_one": ("triangles_data", lambda v: v * 7.0),
    "deformed_source_short": ("deformed_source", lambda v: v[:-4]),
    "shape_lies": ("vertices_shape", lambda v: v + 3),
    "fade_inf": ("vertex_fade", lambda v: np.where(np.arange(len(v)) == 0, np.inf, v)),
    "scale_zero": ("similarity_scale", lambda v: np.array(0.0)),
    "rotation_not_orthonormal": ("similarity_rotation", lambda v: v * 3.0),
    "stats_not_json": ("stats_json", lambda v: np.array("{oops")),
}


@pytest.mark.parametrize("name", sorted(TAMPERS))
def test_tampered_cache_is_recomputed_with_a_warning(topo, name):
    folder, src, refined, markers, out, first, arrays, _ = topo
    field, fn = TAMPERS[name]
    cache = folder / ("keys" + pipeline.CACHE_SUFFIX)
    np.savez(cache, **_tamper(arrays, field, fn))          # the key is kept
    diag = Diagnostics()
    result = pipeline.generate_file(src, refined, out, markers=markers, diagnostics=diag)
    assert result.summary["correspondence"]["cached"] is False
    assert any("damaged" in str(w) for w in diag.warnings), [str(w) for w in diag.warnings]
    assert out.read_bytes() == first                       # the same layer as a fresh run
    with np.load(cache, allow_pickle=False) as z:          # and a sound cache again
        assert cache_problem({k: z[k] for k in z.files}, *_sizes(result)) is None


def _sizes(result):
    s, t = result.source, result.target
    return (s.point_count, s.mesh.triangle_count, t.point_count, t.mesh.triangle_count)


def test_sound_cache_passes_the_check(topo):
    *_, arrays, first_result = topo
    assert cache_problem(arrays, *_sizes(first_result)) is None


def test_object_arrays_are_never_unpickled(topo, tmp_path):
    *_, arrays, first_result = topo
    called = tmp_path / "called"

    class Evil:
        def __reduce__(self):
            return (open, (str(called), "w"))

    bad = dict(arrays)
    bad["deformed_source"] = np.array([Evil()], dtype=object)
    path = tmp_path / "evil.npz"
    np.savez(path, **bad)
    assert load_cached(str(path), str(arrays["key"]), _sizes(first_result)) is None
    assert not called.exists()


def test_cache_never_replaces_an_input_or_an_unrelated_file(topo, tmp_path):
    folder, src, refined, markers, out, first, arrays, result = topo
    from usdfacekey.engine.correspondence import Correspondence
    c = Correspondence.from_arrays(arrays)
    unrelated = tmp_path / "notes.npz"
    unrelated.write_bytes(b"my own notes")
    warnings = []
    assert not save_cache(str(unrelated), c, warn=warnings.append)
    assert unrelated.read_bytes() == b"my own notes" and "not a usdfacekey cache" in warnings[-1]
    before = markers.read_bytes()
    assert not save_cache(str(markers), c, protected=[str(markers)], warn=warnings.append)
    assert markers.read_bytes() == before and "one of the inputs" in warnings[-1]
    link = tmp_path / ("x" + pipeline.CACHE_SUFFIX)
    link.symlink_to(unrelated)
    assert not save_cache(str(link), c, warn=warnings.append)
    assert unrelated.read_bytes() == b"my own notes"
    # --cache PATH naming an input through the job: refused with a warning, the input intact.
    diag = Diagnostics()
    before = refined.read_bytes()
    pipeline.generate_file(src, refined, tmp_path / "k2.usda", markers=markers, cache=str(refined),
                           diagnostics=diag)
    assert refined.read_bytes() == before
    assert any("not written" in str(w) for w in diag.warnings)


def test_unrelated_file_at_the_sidecar_name_is_left_alone(topo, tmp_path):
    folder, src, refined, markers, out, first, arrays, _ = topo
    o = tmp_path / "k.usda"
    sidecar = tmp_path / ("k" + pipeline.CACHE_SUFFIX)
    sidecar.write_bytes(b"someone's notes, not a cache")
    diag = Diagnostics()
    result = pipeline.generate_file(src, refined, o, markers=markers, diagnostics=diag)
    assert result.summary["correspondence"]["cached"] is False
    assert sidecar.read_bytes() == b"someone's notes, not a cache"
    assert any("not a usdfacekey cache" in str(w) for w in diag.warnings)

"""Structural comparison of two USD layers, with a float tolerance.

The usd-core wheel ships no ``usddiff``; this compares what matters for
regression tests: layer metadata, sublayers, the prim tree (specifier, type,
metadata), properties (type, variability, default values, time samples,
relationship targets, metadata). Numbers compare with
``|a - b| <= atol + rtol * |b|``; everything else exactly.

    differences = diff_files("a.usda", "b.usdc")   # [] when equivalent
"""

from __future__ import annotations

import os

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, Vt

from ..errors import UsdFaceKeyError
from .layerfiles import _regular, check_layer_files
from .stage import tf_message

#: Default tolerances of :func:`diff_files` (float32 storage is ~6e-8 relative).
RTOL = 1e-6
ATOL = 1e-6

# Fields that are compared by the dedicated code below (or carry no content).
_SKIP_PRIM_FIELDS = {"primChildren", "properties", "specifier", "typeName", "subLayers",
                     "subLayerOffsets"}
_SKIP_PROP_FIELDS = {"default", "timeSamples", "targetPaths", "connectionPaths", "typeName",
                     "variability", "custom"}


def open_layer(path):
    if not os.path.exists(path):
        raise UsdFaceKeyError("file does not exist", file=path, code="file.missing")
    _regular(path, "input")          # never open a FIFO or a device
    try:
        layer = Sdf.Layer.FindOrOpen(path)
    except Tf.ErrorException as e:
        raise UsdFaceKeyError(f"cannot open as a USD layer ({tf_message(e, path)})", file=path,
                              code="file.unreadable") from None
    if layer is None:
        raise UsdFaceKeyError("cannot open as a USD layer", file=path, code="file.unreadable")
    return layer


def flattened_layer(path):
    """The composed stage of ``path`` flattened into one anonymous layer."""
    if not os.path.exists(path):
        raise UsdFaceKeyError("file does not exist", file=path, code="file.missing")
    held = check_layer_files(path)   # no FIFO/device layer  # noqa: F841
    try:
        stage = Usd.Stage.Open(path)
    except Tf.ErrorException as e:
        raise UsdFaceKeyError(f"cannot open as a USD stage ({tf_message(e, path)})", file=path,
                              code="file.unreadable") from None
    return stage.Flatten()


def _numeric(value):
    """A float64 numpy array for numeric values (scalars, Gf vectors/matrices, Vt arrays), else None."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return None
    if isinstance(value, (int, float)):
        return np.asarray(float(value))
    try:
        arr = np.asarray(value)
    except Exception:  # noqa: BLE001 - not convertible
        return None
    if arr.dtype.kind in "fiu" and arr.dtype.kind != "b":
        return arr.astype(np.float64)
    return None


def values_equal(a, b, rtol=RTOL, atol=ATOL):
    if isinstance(a, (Gf.Quatf, Gf.Quatd, Gf.Quath)) and type(a) is type(b):
        a = [a.GetReal(), *a.GetImaginary()]
        b = [b.GetReal(), *b.GetImaginary()]
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(values_equal(a[k], b[k], rtol, atol) for k in a)
    na, nb = _numeric(a), _numeric(b)
    if na is not None and nb is not None:
        if na.shape != nb.shape:
            return False
        return bool(np.all(np.abs(na - nb) <= atol + rtol * np.abs(nb)))
    if na is not None or nb is not None:
        return False
    return a == b


def _show(value, limit=80):
    text = str(value)
    if isinstance(value, (Vt.Vec3fArray, Vt.FloatArray, Vt.IntArray, Vt.TokenArray,
                          Vt.Vec3dArray, Vt.DoubleArray)) or len(text) > limit:
        try:
            n = len(value)
            text = f"<{type(value).__name__} of {n}>" if len(text) > limit else text
        except TypeError:
            text = text[:limit] + "..."
    return text


def _array_detail(a, b, rtol, atol):
    na, nb = _numeric(a), _numeric(b)
    if na is None or nb is None:
        return ""
    if na.shape != nb.shape:
        return f" (length {na.shape[0] if na.ndim else 1} vs {nb.shape[0] if nb.ndim else 1})"
    d = np.abs(na - nb)
    return f" (max |difference| {d.max():.3g})"


def _fields(spec, skip):
    return {k: spec.GetInfo(k) for k in spec.ListInfoKeys() if k not in skip}


def _diff_fields(where, fa, fb, out, rtol, atol, prefix=""):
    for key in sorted(set(fa) | set(fb)):
        if key in fa and key in fb and isinstance(fa[key], dict) and isinstance(fb[key], dict):
            _diff_fields(where, fa[key], fb[key], out, rtol, atol, prefix + key + ".")
            continue
        if key not in fb:
            out.append(f"{where}: metadata '{prefix}{key}' only in A")
        elif key not in fa:
            out.append(f"{where}: metadata '{prefix}{key}' only in B")
        elif not values_equal(fa[key], fb[key], rtol, atol):
            out.append(f"{where}: metadata '{prefix}{key}' differs: {_show(fa[key])} vs "
                       f"{_show(fb[key])}")


def _diff_property(pa, pb, out, rtol, atol):
    where = str(pa.path)
    if type(pa) is not type(pb):
        out.append(f"{where}: attribute vs relationship")
        return
    if isinstance(pa, Sdf.AttributeSpec):
        if pa.typeName != pb.typeName:
            out.append(f"{where}: type {pa.typeName} vs {pb.typeName}")
        if pa.variability != pb.variability:
            out.append(f"{where}: variability {pa.variability} vs {pb.variability}")
        ha, hb = pa.HasDefaultValue(), pb.HasDefaultValue()
        if ha != hb:
            out.append(f"{where}: default value only in {'A' if ha else 'B'}")
        elif ha and not values_equal(pa.default, pb.default, rtol, atol):
            out.append(f"{where}: value differs{_array_detail(pa.default, pb.default, rtol, atol)}: "
                       f"{_show(pa.default)} vs {_show(pb.default)}")
        layer_a, layer_b = pa.layer, pb.layer
        ta = layer_a.ListTimeSamplesForPath(pa.path)
        tb = layer_b.ListTimeSamplesForPath(pb.path)
        if list(ta) != list(tb):
            out.append(f"{where}: time samples at {list(ta)} vs {list(tb)}")
        else:
            for t in ta:
                va = layer_a.QueryTimeSample(pa.path, t)
                vb = layer_b.QueryTimeSample(pb.path, t)
                if not values_equal(va, vb, rtol, atol):
                    out.append(f"{where}: time sample {t} differs{_array_detail(va, vb, rtol, atol)}")
    else:
        a = list(pa.targetPathList.GetAddedOrExplicitItems())
        b = list(pb.targetPathList.GetAddedOrExplicitItems())
        if a != b or pa.targetPathList.isExplicit != pb.targetPathList.isExplicit:
            out.append(f"{where}: targets differ ({len(a)} vs {len(b)})")
    _diff_fields(where, _fields(pa, _SKIP_PROP_FIELDS), _fields(pb, _SKIP_PROP_FIELDS), out,
                 rtol, atol)


def _diff_named(specs_a, specs_b, only_in, compare, out):
    """Pair specs by name: ``only_in(spec) + " A"/" B"`` for the unpaired, ``compare(a, b)`` for pairs."""
    named_a = {spec.name: spec for spec in specs_a}
    named_b = {spec.name: spec for spec in specs_b}
    for name in sorted(set(named_a) | set(named_b)):
        if name not in named_b:
            out.append(f"{only_in(named_a[name])} A")
        elif name not in named_a:
            out.append(f"{only_in(named_b[name])} B")
        else:
            compare(named_a[name], named_b[name])


def _diff_prim(sa, sb, out, rtol, atol):
    where = str(sa.path)
    if sa.specifier != sb.specifier:
        out.append(f"{where}: specifier {sa.specifier} vs {sb.specifier}")
    if sa.typeName != sb.typeName:
        out.append(f"{where}: type '{sa.typeName}' vs '{sb.typeName}'")
    _diff_fields(where, _fields(sa, _SKIP_PRIM_FIELDS), _fields(sb, _SKIP_PRIM_FIELDS), out,
                 rtol, atol)
    _diff_named(sa.properties, sb.properties, lambda spec: f"{where}.{spec.name}: only in",
                lambda a, b: _diff_property(a, b, out, rtol, atol), out)
    kids_a = {c.name: c for c in sa.nameChildren}
    kids_b = {c.name: c for c in sb.nameChildren}
    _diff_named(sa.nameChildren, sb.nameChildren, lambda spec: f"{spec.path}: prim only in",
                lambda a, b: _diff_prim(a, b, out, rtol, atol), out)
    order_a = [c.name for c in sa.nameChildren if c.name in kids_b]
    order_b = [c.name for c in sb.nameChildren if c.name in kids_a]
    if order_a != order_b:
        out.append(f"{where}: children in a different order")


def diff_layers(a, b, rtol=RTOL, atol=ATOL):
    """Differences between two Sdf layers, as readable lines (empty when equivalent)."""
    out = []
    if list(a.subLayerPaths) != list(b.subLayerPaths):
        out.append(f"/: subLayers {list(a.subLayerPaths)} vs {list(b.subLayerPaths)}")
    offsets_a = [(o.offset, o.scale) for o in a.subLayerOffsets]
    offsets_b = [(o.offset, o.scale) for o in b.subLayerOffsets]
    if offsets_a != offsets_b:
        out.append(f"/: subLayer offsets {offsets_a} vs {offsets_b}")
    _diff_prim(a.pseudoRoot, b.pseudoRoot, out, rtol, atol)
    return out


def diff_files(path_a, path_b, composed=False, rtol=RTOL, atol=ATOL):
    """Differences between two USD files (their root layers, or with ``composed`` their flattened stages)."""
    if composed:
        return diff_layers(flattened_layer(path_a), flattened_layer(path_b), rtol, atol)
    return diff_layers(open_layer(path_a), open_layer(path_b), rtol, atol)

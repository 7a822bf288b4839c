"""Shaded review pictures of deformed shapes (matplotlib Agg, optional dependency).

The renderer (:func:`render`) draws a deformed face orthographically from the
front, the side (the character's left profile) or three-quarter: per-vertex
normals computed from the deformed points, back faces culled, triangles
painted far to near, Lambertian key and fill lights plus ambient. A heat map
(error or difference, mm) uses the review page's discrete colours
(:data:`usdfacekey.review.viewer.HEAT_COLORS`) with a legend in mm.

Sheets:

- :func:`shape_sheet`: one shape, a row per version (neutral, this layer,
  compare layers, truth, source) and columns front, side, mouth close-up and
  eye close-up; with a truth, one more row: the error of each version against
  it (front and side heat maps);
- :func:`overview_sheet`: every shape of one version at weight 1, front view;
- :func:`evaluation_sheet`: what ``evaluate --preview`` writes per held-out shape.

Close-up boxes come from the shapes themselves (:func:`focus_boxes`): the
points that the ``mouth*``/``jaw*`` (``eye*``) shapes move most.
"""

from __future__ import annotations

import math

import numpy as np

from .pictures import picture_paths, require_matplotlib, save_figure
from .viewer import HEAT_COLORS

#: Yaw (degrees) of each view about the up axis; -90 looks at the character's left (+x) side.
VIEWS = {"front": 0.0, "side": -90.0, "threequarter": -35.0}
_KEY = np.array([-0.45, 0.55, 0.75]) / np.linalg.norm([-0.45, 0.55, 0.75])
_FILL = np.array([0.7, 0.05, 0.45]) / np.linalg.norm([0.7, 0.05, 0.45])
SKIN = np.array([0.80, 0.72, 0.66])
BACKGROUND = "#1d2025"


def rotation(view):
    """3x3 rotation of a view (``VIEWS`` name or a yaw in degrees): view = points @ R.T."""
    yaw = math.radians(VIEWS[view] if isinstance(view, str) else float(view))
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def vertex_normals(points, triangles):
    """Area-weighted unit vertex normals ``(n, 3)``."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    face = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    n = np.zeros_like(p)
    for k in range(3):
        np.add.at(n, t[:, k], face)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


def heat_norm(vmax):
    """(ListedColormap, BoundaryNorm) of the discrete heat map from 0 to ``vmax`` mm."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    bins = len(HEAT_COLORS)
    vmax = float(vmax) if vmax and vmax > 0 else 1e-3
    return ListedColormap(list(HEAT_COLORS)), BoundaryNorm(np.linspace(0, vmax, bins + 1), bins)


def nice_ceil(x):
    """Smallest of 1, 2, 2.5, 5 x 10^k not below ``x`` (0.1 for x <= 0)."""
    if not x > 0:
        return 0.1
    e = 10.0 ** math.floor(math.log10(x))
    for step in (1, 2, 2.5, 5, 10):
        if step * e >= x * (1 - 1e-9):
            return step * e
    return 10 * e


def view_box(points, view="front", mask=None, margin=0.06, aspect=None):
    """``(xmin, xmax, ymin, ymax)`` of ``points[mask]`` in a view, padded to ``aspect`` (h / w)."""
    p = np.asarray(points) @ rotation(view).T
    if mask is not None and np.any(mask):
        p = p[mask]
    lo, hi = p[:, :2].min(axis=0), p[:, :2].max(axis=0)
    size = hi - lo
    pad = margin * max(size.max(), 1e-12)
    lo, hi = lo - pad, hi + pad
    if aspect:
        w, h = hi - lo
        if h / w < aspect:
            grow = (w * aspect - h) / 2
            lo[1], hi[1] = lo[1] - grow, hi[1] + grow
        else:
            grow = (h / aspect - w) / 2
            lo[0], hi[0] = lo[0] - grow, hi[0] + grow
    return (lo[0], hi[0], lo[1], hi[1])


def focus_boxes(points, shapes, aspect=0.75, share=0.5):
    """Front-view close-up boxes ``{"mouth": box, "eye": box}`` from the shapes that move them.

    ``shapes``: ``{name: (n, 3) offsets}``. For the mouth, each ``mouth*`` shape
    (else each ``jaw*`` one) gives the box of the points it moves by more than
    ``share`` of its peak; the close-up is the median of those boxes (robust to
    a shape that moves half the face), padded. For the eye the same with the
    ``eyeBlink*`` (else ``eye*``) shapes, on the character's left (+x) side. A
    missing group falls back to the lower / upper half of the face.
    """
    points = np.asarray(points)
    rot = rotation("front")
    flat = (points @ rot.T)[:, :2]
    left = points[:, 0] > np.median(points[:, 0])
    boxes = {}
    for key, choices in (("mouth", ("mouth", "jaw")), ("eye", ("eyeblink", "eye"))):
        found = []
        for prefix in choices:
            for name, off in shapes.items():
                if not name.lower().startswith(prefix):
                    continue
                length = np.linalg.norm(off, axis=1)
                if key == "eye":       # shapes of the left eye only, e.g. eyeBlinkLeft, not ...Right
                    if not left.any() or length[left].max() < 0.5 * length.max():
                        continue
                    length = np.where(left, length, 0.0)
                moving = length > share * length.max() if length.max() > 0 else length > 0
                if moving.sum() >= 3:
                    p = flat[moving]
                    found.append([*p.min(axis=0), *p.max(axis=0)])
            if found:
                break
        if found:
            lo_x, lo_y, hi_x, hi_y = np.median(np.array(found), axis=0)
            mask = ((flat[:, 0] >= lo_x) & (flat[:, 0] <= hi_x) & (flat[:, 1] >= lo_y)
                    & (flat[:, 1] <= hi_y))
        else:
            mid = np.median(points[:, 1])
            mask = points[:, 1] < mid if key == "mouth" else points[:, 1] > mid
        boxes[key] = view_box(points, "front", mask, margin=0.3, aspect=aspect)
    return boxes


def render(ax, points, triangles, view="front", values=None, vmax=None, box=None, title=None,
           normals=None):
    """Draw one shaded face into ``ax``; returns a ScalarMappable for a heat legend, or None.

    Parameters
    ----------
    points : (n, 3) float
        Deformed points (mm), y up, facing +z.
    triangles : (m, 3) int
    view : str or float
        A :data:`VIEWS` name or a yaw in degrees.
    values : (n,) float, optional
        Heat map values (mm); drawn with the discrete heat colours up to ``vmax``.
    box : (xmin, xmax, ymin, ymax), optional
        In the view's coordinates; triangles outside are skipped.
    """
    import matplotlib.cm as cm
    from matplotlib.collections import PolyCollection
    rot = rotation(view)
    p = np.asarray(points, dtype=np.float64) @ rot.T
    t = np.asarray(triangles, dtype=np.int64)
    nrm = (normals if normals is not None else vertex_normals(points, t)) @ rot.T
    face = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    keep = face[:, 2] > 0
    if box is None:
        box = view_box(points, view)
    corners = p[t]
    inside = ((corners[:, :, 0].max(axis=1) >= box[0]) & (corners[:, :, 0].min(axis=1) <= box[1])
              & (corners[:, :, 1].max(axis=1) >= box[2]) & (corners[:, :, 1].min(axis=1) <= box[3]))
    keep &= inside
    idx = np.flatnonzero(keep)
    order = idx[np.argsort(corners[idx, :, 2].mean(axis=1), kind="stable")]
    n = nrm[t[order]].mean(axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    d = 0.72 * np.clip(n @ _KEY, 0, 1) + 0.28 * np.clip(n @ _FILL, 0, 1)
    mappable = None
    if values is None:
        rgb = SKIN[None, :] * (0.22 + 0.78 * d[:, None])
    else:
        v = np.asarray(values, dtype=np.float64)[t[order]].mean(axis=1)
        vmax = float(vmax if vmax else nice_ceil(float(np.max(values)) if len(values) else 0))
        cmap, norm = heat_norm(vmax)
        rgb = cmap(norm(v))[:, :3] * (0.55 + 0.45 * d[:, None])
        mappable = cm.ScalarMappable(norm=norm, cmap=cmap)
    rgb = np.clip(rgb, 0, 1)
    ax.add_collection(PolyCollection(corners[order][:, :, :2], facecolors=rgb, edgecolors=rgb,
                                     linewidths=0.2, antialiaseds=False))
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])
    ax.set_aspect("equal")
    ax.set_facecolor(BACKGROUND)
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_visible(False)
    if title:
        ax.set_title(title, fontsize=7, color="#dde1e6", pad=2)
    return mappable


def _legend(fig, mappable, ax, label="mm"):
    cb = fig.colorbar(mappable, ax=ax, fraction=0.05, pad=0.02)
    cb.ax.tick_params(labelsize=6, colors="#dde1e6")
    cb.set_label(label, fontsize=6, color="#dde1e6")
    return cb


def _figure(rows, cols, cell=(2.0, 2.0), dpi=80):
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(rows, cols, figsize=(cell[0] * cols, cell[1] * rows + 0.5), dpi=dpi,
                             squeeze=False)
    fig.patch.set_facecolor(BACKGROUND)
    return fig, axes


def _save(fig, path, dpi, top=None):
    fig.tight_layout(rect=(0, 0, 1, top) if top else None)
    return save_figure(fig, path, dpi, facecolor=fig.get_facecolor())


def _fit(text, width=34):
    return text if len(text) <= width else text[:width - 1] + "\u2026"


def shape_sheet(path, shape, rest, triangles, versions, boxes, truth=None, other_meshes=None,
                dpi=80):
    """One shape, deformed and shaded: a row per version, then an error row against the truth.

    Parameters
    ----------
    shape : str
    rest : (n, 3) mm
    versions : list of (label, (n, 3) offsets mm or None)
        ``None``: the version lacks the shape (its row says so).
    boxes : dict from :func:`focus_boxes`
    truth : (label, (n, 3) offsets), optional
        Adds the truth row and a row of error heat maps (front, side) of every version.
    other_meshes : list of (label, rest (k, 3), triangles, offsets or None, boxes), optional
        E.g. the source character's same shape (own mesh and units).
    """
    require_matplotlib()
    rest = np.asarray(rest, dtype=np.float64)
    rows = [("neutral", rest, triangles, boxes)]
    rows += [(label, None if off is None else rest + off, triangles, boxes) for label, off in versions]
    if truth is not None:
        rows.append((truth[0], rest + truth[1], triangles, boxes))
    for label, orest, otri, off, obox in other_meshes or ():
        rows.append((label, None if off is None else orest + off, otri, obox))
    err_versions = [(label, off) for label, off in versions if off is not None] if truth is not None else []
    n_rows = len(rows) + (1 if err_versions else 0)
    cols = ["front", "side", "mouth", "eye"]
    fig, axes = _figure(n_rows, 4, cell=(2.1, 2.1), dpi=dpi)
    for r, (label, pts, tri, bx) in enumerate(rows):
        for c, col in enumerate(cols):
            ax = axes[r, c]
            title = _fit(f"{label}: {col}")
            if pts is None:
                ax.set_facecolor(BACKGROUND)
                ax.set_xticks([])
                ax.set_yticks([])
                ax.set_title(_fit(f"{label}: no {shape}"), fontsize=7, color="#dde1e6", pad=2)
                continue
            view = "side" if col == "side" else "front"
            box = bx.get(col) if col in ("mouth", "eye") else None
            render(ax, pts, tri, view, box=box, title=title)
    if err_versions:
        err = [(label, np.linalg.norm(off - truth[1], axis=1)) for label, off in err_versions]
        vmax = nice_ceil(max(float(e.max()) for _, e in err))
        panels = [(label, e, view) for label, e in err for view in ("front", "side")][:4]
        for c in range(4):
            ax = axes[-1, c]
            if c >= len(panels):
                ax.set_axis_off()
                continue
            label, e, view = panels[c]
            short = _fit(label.split(" (")[0], 24)
            m = render(ax, rest + truth[1], triangles, view, values=e, vmax=vmax,
                       title=f"|{short} - truth|, {view}\nRMS {np.sqrt(np.mean(e ** 2)):.2f} mm")
            if c == len(panels) - 1:
                _legend(fig, m, ax, "error mm")
    fig.suptitle(shape, fontsize=10, color="#dde1e6")
    return _save(fig, path, dpi, top=0.97)


def overview_sheet(path, title, rest, triangles, shapes, cols=8, view="front", dpi=70, box=None):
    """Every shape of ``shapes`` (list of (name, offsets mm)) at weight 1 in one grid."""
    require_matplotlib()
    rest = np.asarray(rest, dtype=np.float64)
    cols = max(1, min(cols, len(shapes)))
    rows = max(1, math.ceil(len(shapes) / cols))
    fig, axes = _figure(rows, cols, cell=(1.5, 1.7), dpi=dpi)
    if box is None:        # around what moves (> 10% of a shape's peak), not the whole head
        moving = np.zeros(len(rest), dtype=bool)
        for _, off in shapes:
            length = np.linalg.norm(off, axis=1)
            if length.max() > 0:
                moving |= length > 0.1 * length.max()
        box = view_box(rest, view, moving, margin=0.08, aspect=1.15)
    for ax, (name, off) in zip(axes.ravel(), shapes):
        render(ax, rest + off, triangles, view, box=box, title=_fit(name, 24))
    for ax in axes.ravel()[len(shapes):]:
        ax.set_axis_off()
    fig.suptitle(title, fontsize=10, color="#dde1e6")
    return _save(fig, path, dpi, top=1 - 0.45 / (1.7 * rows + 0.5))


def evaluation_sheet(path, shape, rest, triangles, predictions, truth, boxes, dpi=80):
    """``evaluate --preview``'s sheet: predictions and truth deformed and shaded (front, side,
    mouth and eye close-ups), then the error heat map of each prediction (front, side).

    ``predictions``: list of (label, (n, 3) offsets mm); ``truth``: (n, 3) offsets mm.
    """
    return shape_sheet(path, shape, rest, triangles, predictions, boxes, truth=("truth", truth),
                       dpi=dpi)


def write_review_pictures(folder, data, shapes=None, progress=None, overview=True, protected=(), force=False):
    """The ``preview`` command's pictures of a :class:`~usdfacekey.review.viewer.ReviewData`.

    Writes ``overview_<pane>.png`` per target pane (all its shapes, front) and
    ``sheet_<shape>.png`` per shape; returns the file names. Every file is checked against
    the output rules (``pictures.picture_paths``: never an input in ``protected``, a link or
    a hand-made PNG without ``force``) before anything is drawn.
    """
    require_matplotlib()
    say = progress or (lambda msg: None)
    meshes = {m.key: m for m in data.meshes}
    layer = data.panes[0]
    mesh = meshes[layer.mesh]
    by_pane = {p.key: {s.name: s for s in p.shapes} for p in data.panes}
    names = [s.name for s in layer.shapes] if shapes is None else list(shapes)
    overviews = []
    if overview:
        for p in data.panes:
            items = [(n, by_pane[p.key][n].offsets) for n in names if n in by_pane[p.key]]
            if p.mesh == layer.mesh and items:
                overviews.append((p, items))
    files = [f"overview_{p.key}.png" for p, _ in overviews] + [f"sheet_{n}.png" for n in names]
    paths = picture_paths(folder, files, protected, force)
    target_shapes = {n: s.offsets for n, s in by_pane[layer.key].items()}
    boxes = focus_boxes(mesh.points, target_shapes)
    source = next((p for p in data.panes if p.kind == "source"), None)
    src_boxes = None
    if source is not None:
        src_mesh = meshes[source.mesh]
        src_boxes = focus_boxes(src_mesh.points, {s.name: s.offsets for s in source.shapes})
    for p, items in overviews:
        say(f"drawing the overview of {p.label}")
        overview_sheet(paths[f"overview_{p.key}.png"], f"{p.label} ({p.kind}): {len(items)} shapes at weight 1",
                       mesh.points, mesh.triangles, items)
    say(f"drawing {len(names)} shape sheets")
    truth = next((p for p in data.panes if p.kind == "truth" and p.mesh == layer.mesh), None)
    for name in names:
        versions = [(p.label,
                     by_pane[p.key][name].offsets if name in by_pane[p.key] else None)
                    for p in data.panes if p.kind in ("layer", "compare") and p.mesh == layer.mesh]
        t = None
        if truth is not None and name in by_pane[truth.key]:
            t = (truth.label, by_pane[truth.key][name].offsets)
        others = []
        if source is not None:
            sm = meshes[source.mesh]
            s = by_pane[source.key].get(name)
            others.append((f"source {source.label}", sm.points, sm.triangles,
                           None if s is None else s.offsets, src_boxes))
        shape_sheet(paths[f"sheet_{name}.png"], name, mesh.points, mesh.triangles, versions, boxes, truth=t,
                    other_meshes=others)
    return files

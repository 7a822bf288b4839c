"""Offscreen pictures of faces and of evaluation results (matplotlib Agg).

matplotlib is optional (the ``preview`` extra); :func:`require_matplotlib`
raises a clear error when it is missing.

The face is drawn as its triangle mesh in a front orthographic view (x to
the right, y up, looking down -z as the shared data's faces face +z):
back-facing triangles (normal z <= 0 after the deformation) are culled and the
rest are painted far to near (painter's algorithm on the centroid depth), so
the back of the head and the mouth interior behind the lips do not show.
Shading is Lambertian from a light at the upper left front; colours are a
value per vertex (displacement or error, mm) averaged per triangle. Here it
draws the regions picture; the per-shape sheets of ``evaluate --preview`` are
:func:`usdfacekey.review.shaded.evaluation_sheet` (deformed, shaded, several views).

Every picture follows the output rules of every writer (:func:`picture_paths` before
drawing, :func:`save_figure` to write): never over an input, never through a symbolic
link nor over a PNG usdfacekey did not write (its ``Software`` text chunk says
``usdfacekey``) without ``force``, through an exclusive temporary file renamed into place.
"""

from __future__ import annotations

import io
import os

import numpy as np

from ..engine.mesh import triangle_cross
from ..errors import UsdFaceKeyError
from ..files import file_starts_with, guard_plain_output, write_output

#: The PNG ``Software`` text chunk of usdfacekey's pictures, and how it reads in the file.
SOFTWARE = "usdfacekey"
PNG_MARKER = b"tEXtSoftware\x00" + SOFTWARE.encode()

LIGHT = np.array([-0.35, 0.45, 1.0]) / np.linalg.norm([-0.35, 0.45, 1.0])


def require_matplotlib():
    """Import matplotlib with the Agg backend, or raise a one-line error naming the extra."""
    try:
        import matplotlib
        matplotlib.use("Agg", force=True)
        import matplotlib.pyplot  # noqa: F401
    except ImportError:
        raise UsdFaceKeyError("previews need matplotlib, which is not installed "
                              "(pip install 'usdfacekey[preview]')", code="dependency") from None
    return matplotlib


def is_our_picture(path) -> bool:
    """True when ``path`` is a PNG usdfacekey wrote (its text chunk names the tool)."""
    return file_starts_with(path, PNG_MARKER)


def picture_paths(folder, names, protected=(), force=False) -> dict:
    """``{name: path to write}`` for the pictures ``names`` in ``folder``, under the output rules
    (``files.guard_plain_output``), all checked before anything is drawn."""
    return {n: guard_plain_output(os.path.join(folder, n), protected, force, ours=is_our_picture,
                                  label="picture") for n in names}


def save_figure(fig, path, dpi, **savefig):
    """Render ``fig`` as PNG (with usdfacekey's text chunk) and write it atomically at ``path``;
    closes the figure and returns ``path``."""
    import matplotlib.pyplot as plt
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": SOFTWARE}, **savefig)
    finally:
        plt.close(fig)
    write_output(path, buf.getvalue(), "picture")
    return path


def view_box(points, mask=None, margin=0.08):
    """``(xmin, xmax, ymin, ymax)`` of ``points[mask]`` in the front view, with a margin."""
    p = np.asarray(points)[mask] if mask is not None and np.any(mask) else np.asarray(points)
    lo, hi = p[:, :2].min(axis=0), p[:, :2].max(axis=0)
    pad = margin * (hi - lo).max()
    return (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)


def face_box(points, shapes, share=0.1, margin=0.08):
    """View box around the points that move by more than ``share`` of a shape's peak in some shape."""
    moving = np.zeros(len(points), dtype=bool)
    for offsets in shapes:
        length = np.linalg.norm(offsets, axis=1)
        if length.max() > 0:
            moving |= length > share * length.max()
    return view_box(points, moving, margin)


def draw_mesh(ax, points, triangles, values=None, cmap="viridis", vmin=0.0, vmax=None, box=None,
              title=None, triangle_colors=None):
    """Draw one face into ``ax``; returns the ScalarMappable for a colour bar (or None)."""
    import matplotlib.cm as cm
    import matplotlib.colors as mcolors
    from matplotlib.collections import PolyCollection
    points = np.asarray(points, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    normal = triangle_cross(points, triangles)
    length = np.linalg.norm(normal, axis=1)
    keep = (normal[:, 2] > 0) & (length > 0)
    corners = points[triangles[keep]]
    order = np.argsort(corners[:, :, 2].mean(axis=1), kind="stable")
    shade = np.clip((normal[keep] / length[keep, None]) @ LIGHT, 0.0, 1.0)[order]
    mappable = None
    if triangle_colors is not None:
        rgb = np.asarray(triangle_colors, dtype=np.float64)[keep][order][:, :3]
        rgb = rgb * (0.45 + 0.55 * shade[:, None])
    elif values is None:
        rgb = np.repeat((0.18 + 0.78 * shade)[:, None], 3, axis=1) * np.array([1.0, 0.96, 0.92])
    else:
        v = np.asarray(values, dtype=np.float64)[triangles[keep]].mean(axis=1)[order]
        vmax = float(vmax if vmax is not None else max(v.max(), 1e-12))
        norm = mcolors.Normalize(vmin=vmin, vmax=max(vmax, 1e-12))
        cmap_obj = cm.get_cmap(cmap) if hasattr(cm, "get_cmap") else __import__("matplotlib").colormaps[cmap]
        rgb = cmap_obj(norm(v))[:, :3] * (0.35 + 0.65 * shade[:, None])
        mappable = cm.ScalarMappable(norm=norm, cmap=cmap_obj)
    rgb = np.clip(rgb, 0, 1)
    coll = PolyCollection(corners[order][:, :, :2], facecolors=rgb, edgecolors=rgb, linewidths=0.15,
                          antialiaseds=False)
    ax.add_collection(coll)
    if box is None:
        box = view_box(points)
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])
    ax.set_aspect("equal")
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=8)
    return mappable


def error_per_shape_plot(path, report, dpi=90):
    """Horizontal bars: RMS per held-out shape for zero, transfer, mapped (and variants)."""
    import matplotlib.pyplot as plt
    held = report["held_out"]
    methods = list(report["methods"])
    order = sorted(held, key=lambda s: report["methods"]["transfer"]["shapes"][s]["rms"])
    fig, ax = plt.subplots(figsize=(6.5, 0.16 * len(held) + 1.2), dpi=dpi)
    y = np.arange(len(order))
    h = 0.8 / len(methods)
    colors = ["#7f7f7f", "#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#8c564b"]
    for j, m in enumerate(methods):
        vals = [report["methods"][m]["shapes"][s]["rms"] for s in order]
        ax.barh(y + (j - (len(methods) - 1) / 2) * h, vals, height=h, color=colors[(j + 1) % len(colors)],
                label=f"{m} (mean {report['methods'][m]['mean']['rms']:.3f})")
    zero = [report["zero"]["shapes"][s]["rms"] for s in order]
    ax.plot(zero, y, "|", color="black", markersize=5, label=f"zero shape (mean {report['zero']['mean']['rms']:.3f})")
    ax.set_yticks(y)
    ax.set_yticklabels(order, fontsize=6)
    ax.set_xscale("log")
    _plain_log_ticks(ax.xaxis)
    ax.set_xlabel("RMS error over all points, mm (log scale)", fontsize=7)
    ax.tick_params(axis="x", labelsize=7)
    ax.legend(fontsize=6, loc="lower right")
    ax.set_title(f"{len(held)} held-out shapes, {len(report['training'])} training", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi)


def _plain_log_ticks(axis):
    """Log axis ticks at 1, 2, 5 x 10^k written as plain numbers, no minor labels (no overlaps)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def curve_plot(path, curve, dpi=90):
    """Mean held-out RMS against the number of training shapes."""
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(4.5, 3.0), dpi=dpi)
    ax.plot(curve["counts"], curve["rms"], "o-", color="#1f77b4", label=curve.get("variant", "mapped"),
            zorder=2)
    # drawn over the curve (on the real pair the two coincide) and named with its value
    ax.axhline(curve["transfer_rms"], color="#d62728", ls=(0, (4, 3)), lw=1.6, zorder=3,
               label=f"plain transfer ({curve['transfer_rms']:.3f})")
    ax.set_xticks(curve["counts"])
    ax.set_xlabel("training shapes (first K of the fixed order)", fontsize=7)
    ax.set_ylabel("mean RMS error, mm", fontsize=7)
    ax.tick_params(labelsize=7)
    ax.set_ylim(bottom=0, top=1.25 * max(max(curve["rms"]), curve["transfer_rms"]))
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(f"learning curve on {len(curve['held_out'])} shapes outside the first "
                 f"{max(curve['counts'])}", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi)


def regions_picture(path, points, triangles, triangle_regions, region_names, title=None, dpi=80, box=None):
    """The face coloured by region (categorical colours)."""
    import matplotlib.pyplot as plt
    palette = plt.get_cmap("tab20")(np.linspace(0, 1, 20))
    colors = palette[np.asarray(triangle_regions) % 20]
    fig, ax = plt.subplots(figsize=(3.2, 3.6), dpi=dpi)
    draw_mesh(ax, points, triangles, box=box, title=title, triangle_colors=colors)
    fig.tight_layout()
    return save_figure(fig, path, dpi)


def write_report_previews(folder, report, pair, predictions, max_sheets=None, progress=None, sheets=None,
                          protected=(), force=False):
    """Contact sheets per held-out shape, the per-shape error plot and the curve; returns file names.

    Every file is checked against the output rules (:func:`picture_paths`: never an input in
    ``protected``, a link or a hand-made PNG without ``force``) before anything is drawn.
    """
    require_matplotlib()
    say = progress or (lambda msg: None)
    tru = pair.truth
    mm = 1000.0 * tru.meters_per_unit
    points, triangles = tru.points, tru.mesh.triangles
    held = report["held_out"]
    sheets = list(held if sheets is None else sheets)
    sheets = sheets if max_sheets is None else sheets[:max_sheets]
    names = [f"sheet_{n}.png" for n in sheets] + ["error_per_shape.png"] + \
        (["learning_curve.png"] if "curve" in report else []) + ["regions.png"]
    paths = picture_paths(folder, names, protected, force)
    box = face_box(points, [tru.shape(n).offsets for n in pair.names])
    from . import shaded  # deferred: shaded imports this module's require_matplotlib
    boxes = shaded.focus_boxes(points * mm, {n: tru.shape(n).offsets * mm for n in pair.names})
    say(f"drawing {len(sheets)} contact sheets")
    for name in sheets:
        i = pair.names.index(name)
        truth = tru.shape(name).offsets
        tr = predictions["transfer"][i]
        mp = predictions["mapped"][i]
        m_tr = report["methods"]["transfer"]["shapes"][name]
        m_mp = report["methods"]["mapped"]["shapes"][name]
        # the shaded renderer of `usdfacekey preview`: deformed versions and truth, error maps
        shaded.evaluation_sheet(paths[f"sheet_{name}.png"], name, points * mm, triangles,
                                [(f"transfer (RMS {m_tr['rms']:.2f} mm)", tr * mm),
                                 (f"mapped (RMS {m_mp['rms']:.2f} mm)", mp * mm)],
                                truth * mm, boxes)
    error_per_shape_plot(paths["error_per_shape.png"], report)
    if "curve" in report:
        curve_plot(paths["learning_curve.png"], report["curve"])
    regions_picture(paths["regions.png"], points, triangles, pair.triangle_regions, pair.region_names,
                    title="regions (truth)", box=box)
    return names

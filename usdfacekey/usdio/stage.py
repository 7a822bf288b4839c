"""Opening a stage and finding its face mesh: the one discovery that read and validate share.

Both ``read_character`` (stops at the first problem) and ``check_asset``
(collects every problem) open stages with :func:`open_stage` and choose the
face mesh with :func:`choose_mesh`; each raises a
:class:`~usdfacekey.errors.UsdFaceKeyError` whose ``code`` the validator
turns into a finding.
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field

from pxr import Tf, Usd, UsdGeom, UsdSkel

from ..errors import UsdFaceKeyError
from .budget import input_bytes, read_budget
from .layerfiles import check_layer_files

#: How many offending items a one-line message lists before "...".
LIST_MAX = 10
#: USD diagnostics kept from one stage open (bytes, lines): a huge broken layer prints megabytes.
CAPTURE_MAX, CAPTURE_LINES = 1 << 20, 50


def summarise(items, limit: int = LIST_MAX) -> str:
    """``"a, b, c"`` or ``"a, b, ... (57 in all)"``."""
    items = list(items)
    head = ", ".join(str(x) for x in items[:limit])
    return head + (f", ... ({len(items)} in all)" if len(items) > limit else "")


@contextmanager
def captured_stderr_fd():
    """Capture what C++ prints on file descriptor 2 (USD diagnostics) into a list of lines."""
    lines = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield lines
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield lines
        finally:
            try:
                sys.stderr.flush()
            except Exception:  # pragma: no cover
                pass
            os.dup2(saved, 2)
            os.close(saved)
            size = tmp.seek(0, 2)
            tmp.seek(0)
            text = tmp.read(CAPTURE_MAX).decode("utf-8", "replace")   # bounded
            lines.extend(ln.strip() for ln in text.splitlines()[:CAPTURE_LINES] if ln.strip())
            if size > CAPTURE_MAX:
                lines.append(f"Warning: -- ({size - CAPTURE_MAX} more bytes of USD diagnostics not shown)")


def usd_detail(text) -> str:
    """The useful sentences of a USD error (drop "Error in 'pxr...' at line N in file ..." noise).

    USD raises one line per error, ``... : 'message'``; the first is the cause
    (e.g. "Sdf crate file corrupt"), the last is usually "Failed to open layer".
    """
    messages = []
    for ln in str(text).splitlines():
        ln = ln.strip()
        if not ln:
            continue
        if " : " in ln and ln.startswith(("Error in", "Warning in", "Coding Error in", "Runtime Error in",
                                          "Warning: in", "Error: in")):
            ln = ln.split(" : ", 1)[1]
        if " -- " in ln and ln.startswith(("Warning", "Error", "Coding Error", "Runtime Error")):
            ln = ln.split(" -- ", 1)[1]
        ln = re.sub(r"\s*\(instantiating stage on stage @[^)]*\)\s*$", "", ln)
        ln = ln.strip().strip("'").strip()
        if ln and ln not in messages:
            messages.append(ln)
    causes = [m for m in messages if not m.startswith("Failed to open layer")] or messages
    return "; ".join(_clip(c) for c in causes[:2]) if causes else "unreadable"


#: Characters of a USD message quoted at most (a 300 MB line with a syntax error stays one short line).
QUOTE_MAX = 300


def _clip(text: str) -> str:
    return text if len(text) <= QUOTE_MAX else text[:QUOTE_MAX] + f"... ({len(text)} characters)"


def tf_message(error, path=None) -> str:
    """The first human message of a Tf.ErrorException, without C++ locations."""
    text = str(error)
    found = re.findall(r" : '(.*?)'\s*(?=\n\s*Error in|$)", text, flags=re.S)
    msg = (found[0] if found else text.strip().splitlines()[-1] if text.strip() else "unknown error")
    return _without_path(" ".join(msg.split()), path)


def _without_path(message: str, path) -> str:
    if path:
        for p in sorted({os.path.abspath(path), os.path.realpath(path), path}, key=len, reverse=True):
            message = message.replace(p + ":", "line ").replace(f"@{p}@", "the file")
    return message


@dataclass
class OpenedStage:
    """A stage opened by :func:`open_stage`; ``notes`` are ``(code, message)`` warnings
    (composition errors, USD diagnostics) that the validator reports and the reader ignores."""

    stage: object
    file: str | None
    notes: list = field(default_factory=list)


def open_stage(path_or_stage, role: str = "input", load_payloads: bool = True) -> OpenedStage:
    """Open a stage (never saved), or raise ``UsdFaceKeyError`` with a ``file.*`` code."""
    if isinstance(path_or_stage, Usd.Stage):
        real = path_or_stage.GetRootLayer().realPath or None
        return OpenedStage(path_or_stage, real)
    path = os.fspath(path_or_stage)
    if not os.path.exists(path):
        raise UsdFaceKeyError(f"{role} file does not exist", file=path, code="file.missing")
    if os.path.isdir(path):
        raise UsdFaceKeyError(f"{role} is a directory, not a USD file", file=path, code="file.directory")
    if not os.access(path, os.R_OK):
        raise UsdFaceKeyError(f"{role} file is not readable (permission denied)", file=path,
                              code="file.permission")
    if os.path.getsize(path) == 0:
        raise UsdFaceKeyError(f"{role} file is empty (0 bytes)", file=path, code="file.empty")
    load = Usd.Stage.LoadAll if load_payloads else Usd.Stage.LoadNone
    stage, problem = None, None
    with captured_stderr_fd() as printed:
        held = check_layer_files(path, role)   # no FIFO/device layer is ever opened
        try:
            with read_budget(input_bytes(layer.realPath for layer in held), path):   # sizes bounded by the files'
                stage = Usd.Stage.Open(path, load)
        except Tf.ErrorException as e:
            problem = usd_detail(e)
        except Exception as e:  # pragma: no cover - defensive: any binding error
            problem = f"{type(e).__name__}: {e}"
    if stage is None:
        detail = problem or (printed and usd_detail(printed[-1])) or "unreadable"
        raise UsdFaceKeyError(f"cannot open as a USD stage ({_without_path(detail, path)})", file=path,
                              code="file.unreadable")
    opened = OpenedStage(stage, path)
    try:
        opened.notes += [("stage.composition", f"composition problem: {err.GetErrorMessage()}")
                         for err in stage.GetCompositionErrors()]
    except Exception:  # pragma: no cover - older usd-core
        pass
    opened.notes += [("stage.usd_diagnostic", f"USD reported: {usd_detail(ln)}") for ln in printed
                     if ln.startswith(("Warning", "Error", "Coding Error", "Runtime Error")) or "--" in ln]
    return opened


def attribute_value(attr):
    """Attribute value at the default time, else its earliest sample (None when unauthored)."""
    if not attr:
        return None
    try:
        value = attr.Get(Usd.TimeCode.Default())
        if value is None and attr.GetNumTimeSamples():
            value = attr.Get(Usd.TimeCode.EarliestTime())
    except Tf.ErrorException as e:      # a damaged value is an input error, located
        raise UsdFaceKeyError(f"cannot read {attr.GetName()} ({usd_detail(e)})", attr.GetStage().GetRootLayer()
                              .realPath or None, str(attr.GetPrim().GetPath()), code="file.corrupt") from None
    return value


@dataclass
class MeshCandidates:
    """Mesh prim paths of a stage: bound with SkelBindingAPI and blend shapes, bound without, plain."""

    with_shapes: list
    bound: list
    plain: list


def find_face_meshes(stage) -> MeshCandidates:
    """Every Mesh of ``stage``, sorted by how likely it is the face."""
    found = MeshCandidates([], [], [])
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        if not prim.HasAPI(UsdSkel.BindingAPI):
            found.plain.append(str(prim.GetPath()))
            continue
        binding = UsdSkel.BindingAPI(prim)
        names = binding.GetBlendShapesAttr().Get() if binding.GetBlendShapesAttr() else None
        targets = binding.GetBlendShapeTargetsRel().GetTargets() if binding.GetBlendShapeTargetsRel() else []
        (found.with_shapes if (names or targets) else found.bound).append(str(prim.GetPath()))
    return found


def choose_mesh(stage, file, mesh_path=None):
    """The face Mesh prim: ``mesh_path``, else the only bound Mesh (with blend shapes, if any has them)."""
    if mesh_path:
        prim = stage.GetPrimAtPath(mesh_path)
        if not prim or not prim.IsValid():
            raise UsdFaceKeyError("no prim at the given mesh path", file, mesh_path, code="mesh.missing")
        if not prim.IsA(UsdGeom.Mesh):
            raise UsdFaceKeyError(f"prim is a {prim.GetTypeName() or 'typeless prim'}, not a Mesh",
                                  file, mesh_path, code="mesh.not_a_mesh")
        return prim
    found = find_face_meshes(stage)
    candidates = found.with_shapes or found.bound
    if not candidates:
        hint = f" (plain meshes: {', '.join(found.plain[:5])})" if found.plain else ""
        raise UsdFaceKeyError("no Mesh with SkelBindingAPI found; the face mesh must be bound with "
                              "UsdSkel.BindingAPI" + hint, file, code="mesh.none")
    if len(candidates) > 1:
        chosen = _whole_character_face(stage, candidates)
        if chosen is None:
            raise UsdFaceKeyError(f"several face meshes ({summarise(candidates)}); choose one with "
                                  f"--mesh PRIMPATH", file, code="mesh.several", details={"candidates": candidates})
        return stage.GetPrimAtPath(chosen)
    return stage.GetPrimAtPath(candidates[0])


#: Attributes naming what a mesh is (``face``, ``lowerTeeth``, ``eyeLeft``, ...): the project's
#: own (FaceKeySettingsAPI) first, then the ``facial:role`` convention of the shared data.
ROLE_ATTRIBUTES = ("facekey:role", "facial:role")


def authored_role(prim):
    """``(role, attribute name)`` authored on a prim, or ``(None, None)``."""
    for name in ROLE_ATTRIBUTES:
        attr = prim.GetAttribute(name)
        if attr and attr.HasAuthoredValue():
            value = attr.Get()
            if value:
                return str(value), name
    return None, None


def _whole_character_face(stage, candidates):
    """The face among several bound meshes of a whole character (teeth, eyes, ... beside it): the
    only one whose role is ``face``, else the one with strictly the most blend shapes among those
    not given another role; None when that is still ambiguous."""
    prims = {c: stage.GetPrimAtPath(c) for c in candidates}
    roles = {c: authored_role(p)[0] for c, p in prims.items()}
    faces = [c for c in candidates if roles[c] == "face"]
    if len(faces) == 1:
        return faces[0]
    pool = faces or [c for c in candidates if roles[c] is None]
    if not pool:
        return None
    count = {c: len(UsdSkel.BindingAPI(prims[c]).GetBlendShapesAttr().Get() or []) for c in pool}
    ranked = sorted(pool, key=lambda c: -count[c])
    if len(ranked) > 1 and count[ranked[0]] == count[ranked[1]]:
        return None
    return ranked[0]

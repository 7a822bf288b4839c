"""Build the two demo characters of sample_assets/ (deterministic, no random numbers).

    python sample_assets/make_samples.py        # writes sample_source.usda, sample_target.usda
                                                # and their whole-character twins *_full.usda

Both faces are the same quad grid (same topology, point order and polygons),
bent into a face-like shell with a nose, eye sockets, lips and a chin:

- ``sample_source.usda`` (``/SampleSource``, centimetres): a narrow, long face
  with a full procedural ARKit-named set of 28 key shapes (``mouthPucker``
  has an inbetween ``half`` at weight 0.5);
- ``sample_target.usda`` (``/SampleTarget``, decimetres): a wide, round face
  of different proportions with a ``faceRegion`` primvar and four "artist"
  shapes in one consistent character style: motion around the mouth is
  amplified, more on the character's left, and spreads outwards (a wide,
  left-dominant smile and jaw).

``sample_source_full.usda`` / ``sample_target_full.usda`` are the same faces as whole
characters: procedural upper and lower teeth and eyeballs (``facial:role`` on every mesh);
the source's lower teeth turn in ``jawOpen`` and slide in ``jaw*``, its eyeballs turn in
``eyeLook*``; the target's artist ``jawOpen`` opens its lower teeth 20% further.

``usdfacekey generate sample_source.usda sample_target.usda -o out.usda`` then
generates the other 24 shapes; the mapped method carries the style (compare
``mouthFrownLeft`` or ``mouthLeft`` with ``--method transfer``).
"""

from __future__ import annotations

import os

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

HERE = os.path.dirname(os.path.abspath(__file__))
NU, NV = 24, 28                     # quads across / down
MOUTH_V, EYE_V, EYE_U, BROW_V = -0.5, 0.32, 0.38, 0.62


def grid():
    """Parametric coordinates ``(n, 2)`` in [-1, 1] x [-1.2, 1.2] and quad faces."""
    u = np.linspace(-1.0, 1.0, NU + 1)
    v = np.linspace(-1.2, 1.2, NV + 1)
    uu, vv = np.meshgrid(u, v)
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    faces = []
    for j in range(NV):
        for i in range(NU):
            a = j * (NU + 1) + i
            faces.append([a, a + 1, a + NU + 2, a + NU + 1])  # counter-clockwise seen from +z
    return uv, np.array(faces, dtype=np.int64)


def g(uv, cu, cv, su, sv):
    return np.exp(-((uv[:, 0] - cu) ** 2 / (2 * su ** 2) + (uv[:, 1] - cv) ** 2 / (2 * sv ** 2)))


def face_shape(uv, width, height, depth, nose, chin):
    """Neutral points ``(n, 3)`` of a face shell (x right = character's left, y up, z front)."""
    x = uv[:, 0] * width
    y = uv[:, 1] * height
    r2 = uv[:, 0] ** 2 + (uv[:, 1] / 1.3) ** 2
    z = depth * np.sqrt(np.maximum(1.6 - r2, 0.05))
    z += nose * depth * g(uv, 0.0, -0.05, 0.12, 0.28)                       # nose
    z -= 0.12 * depth * (g(uv, EYE_U, EYE_V, 0.14, 0.09) + g(uv, -EYE_U, EYE_V, 0.14, 0.09))
    z += 0.10 * depth * g(uv, 0.0, MOUTH_V, 0.28, 0.08)                    # lips
    z += chin * depth * g(uv, 0.0, -0.95, 0.25, 0.12)                      # chin
    return np.stack([x, y, z], axis=1)


def side(uv, sign):
    """Smooth 0..1 mask of one side (sign +1: character's left = +x)."""
    return 1.0 / (1.0 + np.exp(-sign * uv[:, 0] / 0.08))


def shape_fields(uv):
    """Dimensionless offsets ``(n, 3)`` per ARKit name (fractions of the face height)."""
    f = {}
    below = 1.0 / (1.0 + np.exp((uv[:, 1] - (MOUTH_V - 0.04)) / 0.05))
    jaw_w = np.exp(-uv[:, 0] ** 2 / 0.5)
    z = np.zeros(len(uv))

    def vec(dx=z, dy=z, dz=z):
        return np.stack([dx, dy, dz], axis=1)

    f["jawOpen"] = vec(dy=-0.16 * below * jaw_w, dz=-0.03 * below * jaw_w)
    f["jawLeft"] = vec(dx=0.06 * below * jaw_w)
    f["jawRight"] = vec(dx=-0.06 * below * jaw_w)
    f["jawForward"] = vec(dz=0.05 * below * jaw_w)
    for name, s in (("Left", 1), ("Right", -1)):
        corner = g(uv, s * 0.3, MOUTH_V, 0.12, 0.1)
        eye = g(uv, s * EYE_U, EYE_V + 0.07, 0.13, 0.05)
        brow_in = g(uv, s * 0.18, BROW_V, 0.1, 0.08)
        brow_out = g(uv, s * 0.5, BROW_V, 0.12, 0.08)
        brow = g(uv, s * EYE_U, BROW_V, 0.2, 0.08)
        cheek = g(uv, s * 0.45, -0.2, 0.15, 0.15)
        nose = g(uv, s * 0.1, 0.05, 0.06, 0.1)
        f[f"mouthSmile{name}"] = vec(dx=s * 0.04 * corner, dy=0.05 * corner, dz=-0.01 * corner)
        f[f"mouthFrown{name}"] = vec(dx=s * 0.01 * corner, dy=-0.05 * corner)
        f[f"mouthStretch{name}"] = vec(dx=s * 0.05 * corner, dy=-0.01 * corner)
        f[f"eyeBlink{name}"] = vec(dy=-0.06 * eye, dz=0.005 * eye)
        f[f"eyeWide{name}"] = vec(dy=0.03 * eye)
        f[f"browDown{name}"] = vec(dy=-0.04 * brow, dz=0.005 * brow)
        f[f"browOuterUp{name}"] = vec(dy=0.05 * brow_out)
        f[f"cheekSquint{name}"] = vec(dy=0.03 * cheek, dz=0.01 * cheek)
        f[f"noseSneer{name}"] = vec(dy=0.025 * nose, dz=0.005 * nose)
        f[f"mouth{name}"] = vec(dx=s * 0.05 * g(uv, 0.0, MOUTH_V, 0.35, 0.1))
        _ = brow_in
    inner = g(uv, 0.0, BROW_V, 0.22, 0.08)
    f["browInnerUp"] = vec(dy=0.05 * inner)
    lips = g(uv, 0.0, MOUTH_V, 0.3, 0.09)
    f["mouthPucker"] = vec(dx=-0.12 * uv[:, 0] * lips, dz=0.04 * lips)
    f["mouthFunnel"] = vec(dx=-0.06 * uv[:, 0] * lips, dy=-0.02 * np.sign(uv[:, 1] - MOUTH_V) * lips,
                           dz=0.03 * lips)
    f["cheekPuff"] = vec(dx=0.03 * np.sign(uv[:, 0]) * (g(uv, 0.45, -0.35, 0.15, 0.15)
                                                       + g(uv, -0.45, -0.35, 0.15, 0.15)),
                         dz=0.05 * (g(uv, 0.45, -0.35, 0.15, 0.15) + g(uv, -0.45, -0.35, 0.15, 0.15)))
    order = ["browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
             "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "eyeBlinkLeft", "eyeBlinkRight",
             "eyeWideLeft", "eyeWideRight", "jawForward", "jawLeft", "jawOpen", "jawRight",
             "mouthFrownLeft", "mouthFrownRight", "mouthFunnel", "mouthLeft", "mouthPucker",
             "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthStretchLeft",
             "mouthStretchRight", "noseSneerLeft", "noseSneerRight"]
    return {k: f[k] for k in order}


def artist_style(uv, name, field):
    """The target character's own way of moving, the same for every shape.

    A smooth gain field amplifies motion around the mouth, more on the
    character's left, and everything that moves near the mouth also spreads
    outwards in proportion to how much it moves: a wide, left-dominant way of
    moving that a method can learn from a few shapes and carry to the rest.
    """
    mouth = g(uv, 0.0, MOUTH_V, 0.45, 0.3)
    left = side(uv, 1)
    gain = 1.0 + 0.35 * mouth + 0.5 * mouth * left + 0.15 * left
    out = field * gain[:, None]
    motion = np.linalg.norm(field, axis=1)
    out[:, 0] += 0.6 * np.tanh(uv[:, 0] / 0.15) * motion * mouth * gain     # wider
    return out


REGIONS = ["browLeft", "browRight", "eyeLeft", "eyeRight", "nose", "cheekLeft", "cheekRight",
           "mouth", "jaw", "rest"]


def face_regions(uv, faces):
    c = uv[faces].mean(axis=1)
    u, v = c[:, 0], c[:, 1]
    region = np.full(len(faces), REGIONS.index("rest"))
    lr = lambda base: np.where(u > 0, REGIONS.index(base + "Left"), REGIONS.index(base + "Right"))
    inside = (np.abs(u) < 0.85) & (v > -1.1) & (v < 0.95)
    cheek = inside & (np.abs(u) > 0.2) & (v > -0.75) & (v < 0.15)
    region = np.where(cheek, lr("cheek"), region)
    region = np.where(inside & (v < -0.75), REGIONS.index("jaw"), region)
    region = np.where(inside & (np.abs(u) < 0.55) & (v >= -0.75) & (v < -0.3),
                      REGIONS.index("mouth"), region)
    region = np.where(inside & (np.abs(u) < 0.2) & (v >= -0.3) & (v < 0.5),
                      REGIONS.index("nose"), region)
    eye = inside & (np.abs(np.abs(u) - EYE_U) < 0.22) & (v >= 0.15) & (v < 0.5)
    region = np.where(eye, lr("eye"), region)
    region = np.where(inside & (np.abs(u) >= 0.1) & (v >= 0.5), lr("brow"), region)
    region = np.where(inside & (np.abs(u) < 0.1) & (v >= 0.5), REGIONS.index("nose"), region)
    return region


def rotation(axis, degrees):
    """Rotation matrix ``(3, 3)`` about a coordinate axis (0 x, 1 y, 2 z)."""
    c, s_ = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s_, s_, c
    return r


def rigid_offsets(points, rot, pivot, shift=(0.0, 0.0, 0.0)):
    """Offsets ``(n, 3)`` of turning ``points`` by ``rot`` about ``pivot`` and shifting them."""
    return (points - pivot) @ rot.T + pivot + np.asarray(shift) - points


def eyeball(centre, radius, rings=8, segments=12):
    """A UV sphere: points ``(n, 3)`` and faces (quads, triangles at the poles), outward winding."""
    pts = [centre + [0.0, radius, 0.0]]
    for k in range(1, rings):
        th = np.pi * k / rings
        for m in range(segments):
            ph = 2 * np.pi * m / segments
            pts.append(centre + radius * np.array([np.sin(th) * np.sin(ph), np.cos(th), np.sin(th) * np.cos(ph)]))
    pts.append(centre - [0.0, radius, 0.0])
    ring = lambda k, m: 1 + (k - 1) * segments + m % segments
    faces = [[0, ring(1, m), ring(1, m + 1)] for m in range(segments)]
    for k in range(1, rings - 1):
        faces += [[ring(k, m), ring(k + 1, m), ring(k + 1, m + 1), ring(k, m + 1)] for m in range(segments)]
    last = len(pts) - 1
    faces += [[ring(rings - 1, m), last, ring(rings - 1, m + 1)] for m in range(segments)]
    return np.array(pts), faces


def teeth_row(front, height, thickness):
    """A closed curved slab behind ``front (k, 3)`` (points along the lips' arc): the top (or bottom)
    edge ``height`` above (negative: below) and ``thickness`` deep. Points and quads, outward."""
    k = len(front)
    lo, hi = (0.0, height) if height > 0 else (height, 0.0)
    corners = [(lo, 0.0), (hi, 0.0), (hi, -thickness), (lo, -thickness)]   # (dy, dz): front-bottom ... back
    pts = np.array([p + [0.0, dy, dz] for p in front for dy, dz in corners])
    faces = []
    for i in range(k - 1):
        a, b = 4 * i, 4 * (i + 1)
        faces += [[a + c, b + c, b + (c + 1) % 4, a + (c + 1) % 4] for c in range(4)]
    faces += [[0, 1, 2, 3], [4 * (k - 1) + 3, 4 * (k - 1) + 2, 4 * (k - 1) + 1, 4 * (k - 1)]]
    # The faces are wound consistently; make them face outward (positive enclosed volume).
    volume = sum(np.dot(pts[f[0]], np.cross(pts[f[i]], pts[f[i + 1]])) for f in faces for i in (1, 2))
    return pts, (faces if volume > 0 else [f[::-1] for f in faces])


def write_character(path, root_name, meters_per_unit, points, faces, shapes, inbetweens=None,
                    regions=None, doc="", anim_samples=None, region_names=REGIONS, parts=()):
    """Author a character with the shared data's layout (SkelRoot/Geom/Face, Skel, Skel/Anim).

    ``faces`` are quads ``(f, 4)``; ``shapes`` maps names to dense offsets
    ``(n, 3)``; ``regions`` is one index into ``region_names`` per face.
    ``parts``: secondary meshes ``(name, role, points, faces, shapes)`` beside the face, bound the
    same way, with ``facial:role`` and their own BlendShapes (the animation lists the face's shapes
    then theirs).
    """
    inbetweens = inbetweens or {}
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    stage.SetMetadata("comment", "")
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    root = UsdSkel.Root.Define(stage, f"/{root_name}")
    stage.SetDefaultPrim(root.GetPrim())
    layer.documentation = doc
    UsdGeom.Scope.Define(stage, f"/{root_name}/Geom")
    mesh = UsdGeom.Mesh.Define(stage, f"/{root_name}/Geom/Face")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(faces)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.ravel().astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo, hi = points.min(axis=0), points.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    if regions is not None:
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("faceRegion", Sdf.ValueTypeNames.TokenArray,
                                                     UsdGeom.Tokens.uniform)
        pv.Set(Vt.TokenArray(list(region_names)))
        pv.SetIndices(Vt.IntArray.FromNumpy(regions.astype(np.int32)))
    skel = UsdSkel.Skeleton.Define(stage, f"/{root_name}/Skel")
    skel.CreateJointsAttr(Vt.TokenArray(["root"]))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    anim = UsdSkel.Animation.Define(stage, f"/{root_name}/Skel/Anim")
    anim.CreateJointsAttr(Vt.TokenArray(["root"]))
    anim.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(0)]))
    anim.CreateRotationsAttr(Vt.QuatfArray([Gf.Quatf(1)]))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1)]))
    names = list(shapes)
    for part in parts:
        names += [n for n in part[4] if n not in names]
    anim.CreateBlendShapesAttr(Vt.TokenArray(names))
    weights = anim.CreateBlendShapeWeightsAttr(Vt.FloatArray([0.0] * len(names)))
    for t, w in (anim_samples or {}).items():
        weights.Set(Vt.FloatArray([float(w.get(n, 0.0)) for n in names]), Usd.TimeCode(t))
    if anim_samples:
        stage.SetStartTimeCode(min(anim_samples))
        stage.SetEndTimeCode(max(anim_samples))
    root_binding = UsdSkel.BindingAPI.Apply(root.GetPrim())
    root_binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    root_binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    _bind(mesh, skel, list(shapes), shapes, inbetweens, points)
    if parts:
        UsdGeom.Mesh(mesh).GetPrim().CreateAttribute("facial:role", Sdf.ValueTypeNames.Token, True,
                                                    Sdf.VariabilityUniform).Set("face")
    for name, role, part_points, part_faces, part_shapes in parts:
        part = UsdGeom.Mesh.Define(stage, f"/{root_name}/Geom/{name}")
        part.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(part_points, dtype=np.float32)))
        part.CreateFaceVertexCountsAttr(Vt.IntArray([len(f) for f in part_faces]))
        part.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for f in part_faces for i in f]))
        part.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        plo, phi = part_points.min(axis=0), part_points.max(axis=0)
        part.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, plo)), Gf.Vec3f(*map(float, phi))]))
        part.GetPrim().CreateAttribute("facial:role", Sdf.ValueTypeNames.Token, True,
                                       Sdf.VariabilityUniform).Set(role)
        _bind(part, skel, list(part_shapes), part_shapes, {}, part_points)
    layer.Export(path)


def _bind(mesh, skel, names, shapes, inbetweens, points):
    """SkelBindingAPI (rigid to the root joint) and sparse BlendShape children of one mesh."""
    stage = mesh.GetPrim().GetStage()
    lo, hi = points.min(axis=0), points.max(axis=0)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(True, 1).Set(Vt.IntArray([0]))
    binding.CreateJointWeightsPrimvar(True, 1).Set(Vt.FloatArray([1.0]))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    binding.CreateBlendShapesAttr(Vt.TokenArray(names))
    diag = float(np.linalg.norm(hi - lo))
    targets = []
    for name, off in shapes.items():
        bs = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild(name))
        ibs = inbetweens.get(name, {})
        keep = np.linalg.norm(off, axis=1) > 1e-7 * diag
        for _, (_, ib) in ibs.items():
            keep |= np.linalg.norm(ib, axis=1) > 1e-7 * diag
        idx = np.flatnonzero(keep)
        bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(off[idx].astype(np.float32)))
        bs.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
        for ib_name, (weight, ib) in ibs.items():
            shape = bs.CreateInbetween(ib_name)
            shape.SetWeight(weight)
            shape.SetOffsets(Vt.Vec3fArray.FromNumpy(ib[idx].astype(np.float32)))
        targets.append(bs.GetPath())
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)


def character_parts(uv_face, width, height, depth, nose, chin, jaw_degrees, with_shapes, jaw_only=False):
    """Procedural teeth and eyeballs for a face made by ``face_shape`` with these proportions.

    Upper and lower teeth are curved slabs a little behind the lips; the lower teeth turn about a
    hinge behind the mouth by ``jaw_degrees`` in ``jawOpen`` (and slide in jawLeft / jawRight /
    jawForward as the chin does); eyeballs are spheres behind the eye sockets that turn 12 degrees
    in ``eyeLook*`` (on the eyeballs only: the face keeps its shapes). ``with_shapes`` False: no
    shapes; ``jaw_only``: only the lower teeth's ``jawOpen`` (the target's artist shape)."""
    arc = np.linspace(-0.24, 0.24, 9)
    surface = lambda u, v: face_shape(np.stack([u, np.full_like(u, v)], axis=1), width, height, depth, nose, chin)
    gap, thick = 0.07 * depth, 0.12 * depth
    upper_front = surface(arc, MOUTH_V + 0.04) - [0.0, 0.0, gap]
    lower_front = surface(arc, MOUTH_V - 0.04) - [0.0, 0.0, gap]
    upper, upper_faces = teeth_row(upper_front, 0.07 * height, thick)
    lower, lower_faces = teeth_row(lower_front, -0.07 * height, thick)
    mouth = surface(np.zeros(1), MOUTH_V)[0]
    hinge = np.array([0.0, mouth[1] + 0.06 * height, mouth[2] - 0.9 * depth])
    lower_shapes, eye_shapes = {}, {"Left": {}, "Right": {}}
    if with_shapes:
        lower_shapes["jawOpen"] = rigid_offsets(lower, rotation(0, jaw_degrees), hinge)
        if not jaw_only:
            for name, shift in (("jawLeft", (0.05 * height, 0, 0)), ("jawRight", (-0.05 * height, 0, 0)),
                                ("jawForward", (0, 0, 0.04 * height))):
                lower_shapes[name] = rigid_offsets(lower, np.eye(3), hinge, shift)
    radius = 0.11 * width
    parts = [("UpperTeeth", "upperTeeth", upper, upper_faces, {}),
             ("LowerTeeth", "lowerTeeth", lower, lower_faces, dict(sorted(lower_shapes.items())))]
    for side_name, sign in (("Left", 1), ("Right", -1)):
        lid = surface(np.array([sign * EYE_U]), EYE_V)[0]
        centre = lid - [0.0, 0.0, 1.15 * radius]
        pts, faces = eyeball(centre, radius)
        if with_shapes and not jaw_only:
            turns = {f"eyeLookOut{side_name}": (1, 12.0 * sign), f"eyeLookIn{side_name}": (1, -12.0 * sign),
                     f"eyeLookUp{side_name}": (0, -10.0), f"eyeLookDown{side_name}": (0, 10.0)}
            eye_shapes[side_name] = {n: rigid_offsets(pts, rotation(axis, deg), centre)
                                     for n, (axis, deg) in sorted(turns.items())}
        parts.append((f"Eye{side_name}", f"eye{side_name}", pts, faces, eye_shapes[side_name]))
    return parts


def build(folder=HERE):
    uv, faces = grid()
    fields = shape_fields(uv)

    # Source: narrow, long face, 20 cm tall, in centimetres.
    src_h = 10.0
    src = face_shape(uv, width=6.5, height=src_h / 1.2 * 1.0, depth=5.0, nose=0.35, chin=0.05)
    src_shapes = {k: v * src_h * 2 for k, v in fields.items()}
    half = src_shapes["mouthPucker"] * 0.42
    half[:, 0] *= 0.7
    write_character(os.path.join(folder, "sample_source.usda"), "SampleSource", 0.01, src, faces,
                    src_shapes, inbetweens={"mouthPucker": {"half": (0.5, half)}},
                    regions=face_regions(uv, faces),
                    doc="usdfacekey demo source: procedural face with 28 ARKit-named key shapes "
                        "(centimetres). Made by sample_assets/make_samples.py.")

    # Target: wide, round face, 2.1 dm tall, in decimetres, with 4 artist shapes.
    tgt_h = 1.05
    tgt = face_shape(uv, width=0.95, height=tgt_h / 1.2, depth=0.55, nose=0.2, chin=0.12)
    training = ["eyeBlinkLeft", "jawOpen", "mouthSmileLeft", "mouthSmileRight"]
    tgt_shapes = {k: artist_style(uv, k, fields[k]) * tgt_h * 2 for k in training}
    write_character(os.path.join(folder, "sample_target.usda"), "SampleTarget", 0.1, tgt, faces,
                    tgt_shapes, regions=face_regions(uv, faces),
                    anim_samples={1: {}, 12: {"jawOpen": 1.0}, 24: {"mouthSmileLeft": 1.0}},
                    doc="usdfacekey demo target: a wide, round procedural face (decimetres) with "
                        "four artist-made shapes in its own style (wide, left-dominant smile). "
                        "Made by sample_assets/make_samples.py.")

    # The same two faces as whole characters: with procedural teeth and eyeballs. The source's
    # lower teeth open by 10 degrees in jawOpen and its eyeballs turn in eyeLook*; the target's
    # artist jawOpen opens its lower teeth 20% further (12 degrees).
    write_character(os.path.join(folder, "sample_source_full.usda"), "SampleSource", 0.01, src, faces,
                    src_shapes, inbetweens={"mouthPucker": {"half": (0.5, half)}},
                    regions=face_regions(uv, faces),
                    parts=character_parts(uv, 6.5, src_h / 1.2, 5.0, 0.35, 0.05, 10.0, True),
                    doc="usdfacekey demo source, whole character: the face of sample_source.usda with "
                        "procedural teeth and eyeballs and their shapes (centimetres). Made by "
                        "sample_assets/make_samples.py.")
    write_character(os.path.join(folder, "sample_target_full.usda"), "SampleTarget", 0.1, tgt, faces,
                    tgt_shapes, regions=face_regions(uv, faces),
                    anim_samples={1: {}, 12: {"jawOpen": 1.0}, 24: {"mouthSmileLeft": 1.0}},
                    parts=character_parts(uv, 0.95, tgt_h / 1.2, 0.55, 0.2, 0.12, 12.0, True, jaw_only=True),
                    doc="usdfacekey demo target, whole character: the face of sample_target.usda with "
                        "procedural teeth and eyeballs; its artist jawOpen also opens the lower teeth "
                        "(decimetres). Made by sample_assets/make_samples.py.")


if __name__ == "__main__":
    build()
    print("wrote sample_assets/sample_source.usda, sample_target.usda, sample_source_full.usda, "
          "sample_target_full.usda")

"""``usdfacekey inspect FILE [--source SOURCE]``: describe a character and what generate would do."""

from __future__ import annotations

import json

from ..errors import EXIT_OK, Diagnostics

#: Imported with interrupts held before ``run`` (``cli.main``): what ``run`` imports first.
PRELOAD = ("usdfacekey.jobs.contacts", "usdfacekey.jobs.prepare", "usdfacekey.usdio.read")


def add_parser(subparsers):
    i = subparsers.add_parser("inspect", help="describe a character and what generate would do")
    i.add_argument("file", help="a character (.usd, .usda, .usdc), or a layer usdfacekey wrote")
    i.add_argument("--source", help="a source character: list training and generated shapes")
    i.add_argument("--name-map", metavar="MAP.json",
                   help='explicit {"source shape": "target shape"} pairs, before the name rule')
    i.add_argument("--mesh", metavar="PRIMPATH", help="face mesh, if the file has several")
    i.add_argument("--region-primvar", metavar="NAME",
                   help="region primvar / GeomSubset family (default faceRegion)")
    i.add_argument("--role", action="append", metavar="MESH=ROLE",
                   help="role of a secondary mesh (prim path or name), e.g. Wolf3D_Teeth=teeth; repeatable")
    i.add_argument("--json", action="store_true", help="print the description as JSON on stdout")
    i.add_argument("--debug", action="store_true", help="show tracebacks")
    return i


def describe(path, source=None, mesh=None, region_primvar=None, roles=None, name_map=None) -> dict:
    """What ``inspect`` prints, as a JSON-able dict."""
    # Deferred: reading loads pxr and numpy; the parser must not (start-up time).
    from ..jobs.contacts import contacts_summary
    from ..jobs.prepare import same_topology
    from ..usdio.read import read_character
    from ..usdio.stage import find_face_meshes
    from ..usdio.write import PROVENANCE_KEY
    diag = Diagnostics()
    from ..jobs.secondary import describe_handling
    from ..usdio.character import parse_roles
    roles = parse_roles(roles) if isinstance(roles, (list, tuple)) else roles
    char = read_character(path, mesh_path=mesh, region_primvar=region_primvar, diagnostics=diag, roles=roles)
    found = find_face_meshes(char.stage)
    info = {
        "file": path, "mesh": char.mesh_path, "face_meshes": found.with_shapes or found.bound,
        "points": char.point_count, "faces": char.face_count,
        "triangles": char.mesh.triangle_count,
        "orientation": "leftHanded" if char.left_handed else "rightHanded",
        "meters_per_unit": char.meters_per_unit,
        "up_axis": str(char.stage.GetMetadata("upAxis")),
        "shapes": [{"name": s.name, "prim": s.prim_path,
                    "moving_points": int((abs(s.offsets).sum(axis=1) > 0).sum()),
                    "inbetweens": [{"name": ib.name, "weight": ib.weight} for ib in s.inbetweens],
                    **_confidence(char.stage, s.prim_path)}
                   for s in char.shapes],
        "regions": char.region_face_counts(), "region_source": char.region_source,
        "animation": char.animation_path,
        "markers": None if char.markers is None else len(char.markers.source_indices),
        "generated_by_usdfacekey": PROVENANCE_KEY in dict(char.stage.GetRootLayer().customLayerData),
        "warnings": [str(w) for w in diag.warnings],
    }
    src = read_character(source, diagnostics=diag, role="source", read_regions=False, roles=roles) \
        if source else None
    info["secondary"] = [{"mesh": m.path, "role": m.role, "role_origin": m.role_origin, "handling": m.handling,
                          "points": m.point_count, "shapes": m.shape_names,
                          "plan": describe_handling(m, src.secondary if src is not None else None,
                                                    "jaw" in char.region_names)}
                         for m in char.secondary]
    info["warnings"] = [str(w) for w in diag.warnings]
    info["contacts"] = contacts_summary(char, char.markers)   # eyelid margins and lip lines
    if source:
        from ..jobs.naming import name_match
        match = name_match(src, char, name_map, diag)
        info["warnings"] = [str(w) for w in diag.warnings]
        info["plan"] = {
            "source": source,
            "training": list(match.pairs),
            "would_generate": [n for n in src.shape_names if n not in match.pairs],
            "target_only": [n for n in char.shape_names if n not in set(match.pairs.values())],
            "name_matches": match.to_dict()["pairs"],
            "name_rule": "exact names, then the exporter prefix (up to the last '.', '|' or ':') and case "
                         "ignored; --name-map pairs first",
            "same_topology": same_topology(src, char),
            "unit_scale": src.meters_per_unit / char.meters_per_unit,
        }
    return info


def _confidence(stage, prim_path) -> dict:
    """``facekey:confidence`` / ``facekey:predictedRatio`` of a generated BlendShape, if authored."""
    prim = stage.GetPrimAtPath(prim_path)
    label = prim.GetAttribute("facekey:confidence") if prim else None
    if not label or not label.HasAuthoredValue():
        return {}
    ratio = prim.GetAttribute("facekey:predictedRatio")
    value = ratio.Get() if ratio and ratio.HasAuthoredValue() else None
    return {"confidence": str(label.Get()), "predicted_ratio": None if value is None else round(float(value), 4)}


def run(args) -> int:
    info = describe(args.file, args.source, args.mesh, args.region_primvar, args.role, args.name_map)
    if args.json:
        print(json.dumps(info, indent=2, sort_keys=True))
        return EXIT_OK
    mm = info["meters_per_unit"] * 1000
    print(f"{info['file']}")
    print(f"  mesh      {info['mesh']}  ({info['points']} points, {info['faces']} faces, "
          f"{info['triangles']} triangles, {info['orientation']})")
    if len(info["face_meshes"]) > 1:
        print(f"  other face meshes: {', '.join(m for m in info['face_meshes'] if m != info['mesh'])}")
    print(f"  units     metersPerUnit {info['meters_per_unit']:g} (1 unit = {mm:g} mm), "
          f"upAxis {info['up_axis']}")
    print(f"  shapes    {len(info['shapes'])}")
    for s in info["shapes"]:
        ib = (", inbetweens " + ", ".join(f"{x['name']}@{x['weight']:g}" for x in s["inbetweens"])
              if s["inbetweens"] else "")
        conf = (f", confidence {s['confidence']}" + (f" (predicted {s['predicted_ratio']:.2f}x transfer)"
                                                     if s.get("predicted_ratio") is not None else "")
                if "confidence" in s else "")
        print(f"    {s['name']:<22} {s['moving_points']:>6} moving points{ib}{conf}")
    print(f"  regions   {len(info['regions'])} ({info['region_source']})")
    for name, count in info["regions"].items():
        print(f"    {name:<22} {count:>6} faces")
    if info["secondary"]:
        print(f"  secondary meshes {len(info['secondary'])}")
        for m in info["secondary"]:
            shapes = ", ".join(m["shapes"]) or "no shapes"
            print(f"    {m['mesh']:<30} {m['role'] or '(no role)':<11} ({m['role_origin']}) {m['points']:>6} points, "
                  f"{shapes}; {m['plan']}")
    print(f"  animation {info['animation'] or '(none)'}")
    from ..jobs.contacts import format_contacts_summary
    for line in format_contacts_summary(info["contacts"]):
        print(f"  {line}")
    if info["generated_by_usdfacekey"]:
        print("  this layer was written by usdfacekey (see customLayerData)")
    for w in info["warnings"]:
        print(f"  warning: {w}")
    plan = info.get("plan")
    if plan:
        print(f"  generate {plan['source']} -> this file would:")
        print(f"    train on {len(plan['training'])}: {', '.join(plan['training']) or '(none)'}")
        for m in plan["name_matches"]:
            if m["how"] != "exact":
                print(f"      {m['source']} <- {m['target']} "
                      f"({'--name-map' if m['how'] == 'map' else 'prefix and case ignored'})")
        print(f"    generate {len(plan['would_generate'])}: "
              f"{', '.join(plan['would_generate']) or '(none)'}")
        if plan["target_only"]:
            print(f"    leave alone {len(plan['target_only'])}: {', '.join(plan['target_only'])}")
        if not plan["same_topology"]:
            print("    topologies differ: markers are needed (--markers, or facekey:marker* "
                  "authored on the target mesh: " + (f"{info['markers']} present)"
                                                     if info["markers"] is not None
                                                     else "absent)"))
        if not plan["same_topology"]:
            print("    the similarity fitted to the markers brings the source into this file's "
                  "frame and units")
        elif plan["unit_scale"] != 1:
            print(f"    scale the source by {plan['unit_scale']:g} into the target's units")
    else:
        print("  as a target, its shapes would be training samples for the source shapes of the "
              "same names; pass --source SOURCE to see the plan")
    return EXIT_OK

"""Shape-name lists as users type them (pure Python, no numpy)."""

from __future__ import annotations


def parse_names(text) -> list:
    """``"a,b, c"`` (or a list) -> ``["a", "b", "c"]`` (empty entries dropped)."""
    if text is None:
        return []
    if isinstance(text, str):
        text = text.split(",")
    return [t.strip() for t in text if t and t.strip()]


# --------------------------------------------------------------------------- matching source and target names
#
# The rule (README "Shape names"): a target shape is the training sample of the source shape
#   1. that MAP.json (--name-map) pairs it with, {"source name": "target name"};
#   2. else of the same name, exactly;
#   3. else whose name is the same once both are "normalised": the exporter prefix up to the last
#      '.', '|' or ':' removed (Wolf3D_Head.jawOpen, blendShape1.jawOpen, head|jawOpen, Face:jawOpen)
#      and letters compared without case (JawOpen = jawOpen) - only when that normalised name is
#      unique on both sides (two candidates are ambiguous and left unmatched, reported).

#: Characters after the last of which an exporter's prefix ends.
PREFIX_SEPARATORS = ".|:"


def normalised_name(name: str) -> str:
    """``"Wolf3D_Head.JawOpen"`` -> ``"jawopen"``: the exporter prefix dropped, case folded."""
    name = str(name)
    cut = max(name.rfind(c) for c in PREFIX_SEPARATORS)
    stem = name[cut + 1:] if cut >= 0 and cut + 1 < len(name) else name
    return stem.casefold()


class NameMatch:
    """Source shape -> target shape pairs by the rule above.

    Attributes
    ----------
    pairs : dict {source name: target name}
        In source order.
    how : dict {source name: "map" | "exact" | "rule"}
    ambiguous : list of (normalised name, source names, target names)
    """

    def __init__(self, pairs, how, ambiguous):
        self.pairs, self.how, self.ambiguous = pairs, how, ambiguous

    def by_rule(self) -> dict:
        """The pairs the rule or the map made (their names differ)."""
        return {s: t for s, t in self.pairs.items() if self.how[s] != "exact"}

    def to_dict(self) -> dict:
        return {"pairs": [{"source": s, "target": t, "how": self.how[s]} for s, t in self.pairs.items()],
                "ambiguous": [{"name": k, "source": list(a), "target": list(b)} for k, a, b in self.ambiguous]}


def match_names(source_names, target_names, name_map=None) -> NameMatch:
    """Pair ``source_names`` with ``target_names`` (lists of str) by the rule; ``name_map`` is
    ``{source name: target name}`` (already checked: see :func:`check_name_map`)."""
    source_names, target_names = list(source_names), list(target_names)
    pairs, how, used = {}, {}, set()
    for s, t in (name_map or {}).items():
        if s in source_names and t in target_names and t not in used and s not in pairs:
            pairs[s], how[s] = t, "map"
            used.add(t)
    targets = set(target_names)
    for s in source_names:
        if s not in pairs and s in targets and s not in used:
            pairs[s], how[s] = s, "exact"
            used.add(s)
    free_s = [s for s in source_names if s not in pairs]
    free_t = [t for t in target_names if t not in used]
    by_key_s, by_key_t = {}, {}
    for s in free_s:
        by_key_s.setdefault(normalised_name(s), []).append(s)
    for t in free_t:
        by_key_t.setdefault(normalised_name(t), []).append(t)
    ambiguous = []
    for key, ss in by_key_s.items():
        ts = by_key_t.get(key)
        if not ts:
            continue
        if len(ss) == 1 and len(ts) == 1:
            pairs[ss[0]], how[ss[0]] = ts[0], "rule"
        else:
            ambiguous.append((key, ss, ts))
    ordered = {s: pairs[s] for s in source_names if s in pairs}
    return NameMatch(ordered, how, ambiguous)


def check_name_map(data, source_names, target_names) -> list:
    """Problems of a MAP.json's content (``{source name: target name}``), as messages."""
    if not isinstance(data, dict):
        return ['a name map must be a JSON object {"source shape": "target shape", ...}']
    problems = []
    src, tgt = set(source_names), set(target_names)
    seen = {}
    for s, t in data.items():
        if not isinstance(t, str):
            problems.append(f"name map entry '{s}' must map to a target shape name (a string)")
        elif s not in src:
            problems.append(f"name map names '{s}', which is not a source shape")
        elif t not in tgt:
            problems.append(f"name map pairs '{s}' with '{t}', which is not a target shape")
        elif t in seen:
            problems.append(f"name map pairs target shape '{t}' with both '{seen[t]}' and '{s}'")
        elif s != t and s in tgt:
            problems.append(f"name map pairs '{s}' with '{t}', but the target has a shape named '{s}' too")
        elif s != t and t in src:
            problems.append(f"name map pairs '{s}' with '{t}', but the source has a shape named '{t}' too")
        else:
            seen[t] = s
    return problems

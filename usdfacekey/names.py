"""Shape-name lists as users type them (pure Python, no numpy)."""

from __future__ import annotations


def parse_names(text) -> list:
    """``"a,b, c"`` (or a list) -> ``["a", "b", "c"]`` (empty entries dropped)."""
    if text is None:
        return []
    if isinstance(text, str):
        text = text.split(",")
    return [t.strip() for t in text if t and t.strip()]

"""One vocabulary of problem codes (errors.CODE_TOPICS) across the whole package."""

import re
from pathlib import Path

from usdfacekey.errors import CODE_TOPICS

PACKAGE = Path(__file__).resolve().parents[1] / "usdfacekey"
#: ``code="topic.detail"`` and validator findings ``report.error("topic.detail", ...)``.
PATTERNS = (re.compile(r'code="([^"]+)"'), re.compile(r'\.(?:error|warning|info)\(\s*"([a-z_]+(?:\.[a-z_]+)?)"'))


def test_every_code_in_the_package_is_on_a_known_topic():
    found = {}
    for path in PACKAGE.rglob("*.py"):
        for pattern in PATTERNS:
            for code in pattern.findall(path.read_text()):
                found.setdefault(code, path.name)
    assert len(found) > 50                               # the scan sees the package's codes
    bad = {code: where for code, where in found.items()
           if code.split(".", 1)[0] not in CODE_TOPICS or not re.fullmatch(r"[a-z]+(\.[a-z_]+)?", code)}
    assert not bad, f"codes outside errors.CODE_TOPICS or not topic.detail: {bad}"

"""List the longest functions of the package (lines and arguments), longest first.

    python tools/longest_functions.py [N] [ROOT]

Used to keep orchestration functions small (issue 10 measured ``pipeline.run``
at 234 lines and ``method.generate_shapes`` at 201 lines with 25 keyword arguments).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path


def longest_functions(root: Path, count: int) -> list:
    """``(lines, arguments, path, name)`` of the ``count`` longest functions under ``root/usdfacekey``."""
    rows = []
    for path in sorted((root / "usdfacekey").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                arguments = len(node.args.args) + len(node.args.kwonlyargs)
                rows.append((node.end_lineno - node.lineno + 1, arguments, path.relative_to(root), node.name))
    return sorted(rows, reverse=True)[:count]


if __name__ == "__main__":
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    root = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).resolve().parents[1]
    for lines, arguments, path, name in longest_functions(root, count):
        print(f"{lines:4d} lines  {arguments:2d} args  {path}:{name}")

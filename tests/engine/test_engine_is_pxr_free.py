"""The math core never imports pxr (DESIGN.md): it runs where USD is not installed."""

import subprocess
import sys
from pathlib import Path

MATH_MODULES = ["engine.mesh", "engine.gradients", "engine.transfer", "engine.mappings", "engine.weights",
                "engine.method", "engine.style", "engine.guards", "engine.flips", "engine.alignment",
                "engine.correspondence", "engine.metrics", "engine.options", "engine.tolerances", "regions",
                "regions.kmeans", "regions.patches", "regions.segmentation", "regions.motion_patterns",
                "regions.gradient_kmeans", "names"]


def test_math_modules_import_without_pxr():
    code = ("import sys\n"
            "class Block:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'pxr' or name.startswith('pxr.'):\n"
            "            raise ImportError('pxr is blocked')\n"
            "sys.meta_path.insert(0, Block())\n"
            + "".join(f"import usdfacekey.{m}\n" for m in MATH_MODULES)
            + "assert not any(k == 'pxr' or k.startswith('pxr.') for k in sys.modules)\n")
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr

"""usdio.budget (issue 16): a crate whose counts are patched to 2^31 fails at once and is a
located input error; the cap is lifted afterwards."""

from __future__ import annotations

import resource
import struct
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import make_corpus  # noqa: E402

from usdfacekey.errors import UsdFaceKeyError  # noqa: E402
from usdfacekey.usdio.read import read_character  # noqa: E402


def test_patched_counts_fail_fast_and_the_cap_is_lifted(tmp_path, monkeypatch):
    from pxr import Sdf

    from usdfacekey.usdio import budget
    monkeypatch.setattr(budget, "READ_BUDGET_PER_CORE", 32 << 20)   # the same cap on any machine
    src, tgt = make_corpus.write_valid_pair(tmp_path)
    crate = tmp_path / "tgt.usdc"
    Sdf.Layer.FindOrOpen(tgt).Export(str(crate))
    data = crate.read_bytes()
    before = resource.getrlimit(resource.RLIMIT_AS)
    failures = 0
    for value in (make_corpus.GRID ** 2, 4 * (make_corpus.GRID - 1) ** 2, 2):
        patched = tmp_path / f"p{value}.usdc"
        patched.write_bytes(data.replace(struct.pack("<Q", value), struct.pack("<Q", 1 << 31)))
        try:
            read_character(str(patched))
        except UsdFaceKeyError as e:
            failures += 1
            assert e.code.startswith(("file", "mesh", "blendshape", "offsets", "regions", "stage"))
        except Exception as e:  # noqa: BLE001 - USD's own error for a layer it cannot open is fine too
            assert type(e).__name__ == "ErrorException", repr(e)
            failures += 1
        assert resource.getrlimit(resource.RLIMIT_AS) == before
    assert failures >= 2
    read_character(tgt)                                 # and good files still read


def test_memory_error_inside_is_an_input_error():
    from usdfacekey.usdio.budget import read_budget
    with pytest.raises(UsdFaceKeyError, match="declares more data"):
        with read_budget(10, "x.usdc"):
            raise MemoryError

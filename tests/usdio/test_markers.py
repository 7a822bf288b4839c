"""The one marker reader: MARKERS.json, strict and lenient, with one error vocabulary."""

import pytest

from usdfacekey.errors import UsdFaceKeyError
from usdfacekey.usdio.markers import parse_markers_json, read_markers_json


def test_markers_json_round_trip(tmp_path):
    path = tmp_path / "m.json"
    path.write_text('{"markers": [{"name": "a", "source": 1, "target": 2}, {"name": "b", "source": 3, "target": 4}]}')
    m = read_markers_json(path)
    assert m.names == ("a", "b") and list(m.source_indices) == [1, 3] and list(m.target_indices) == [2, 4]
    engine = m.as_markers()
    assert len(engine) == 2 and engine.names == ("a", "b")


@pytest.mark.parametrize("text, code", [('{"marker": []}', "markers.format"), ("{not json", "markers.json"),
                                        ('{"markers": [{"source": 1.5, "target": 2}]}', "markers.format"),
                                        ('{"markers": [{"source": 1e30, "target": 2}]}', "markers.format")])
def test_bad_markers_files_have_codes(tmp_path, text, code):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(UsdFaceKeyError) as info:
        read_markers_json(path)
    assert info.value.code == code


def test_lenient_parse_lists_every_bad_entry(tmp_path):
    path = tmp_path / "m.json"
    path.write_text('{"markers": [{"source": 1, "target": 2}, {"source": "x"}, 7, {"source": 3, "target": true}]}')
    parsed = parse_markers_json(path)
    assert parsed.pairs.tolist() == [[1, 2]] and parsed.bad_entries == [1, 2, 3]


def test_missing_markers_file(tmp_path):
    with pytest.raises(UsdFaceKeyError) as info:
        read_markers_json(tmp_path / "gone.json")
    assert info.value.code == "file.missing"

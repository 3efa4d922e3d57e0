import numpy as np
import pytest

from momo_prt.core.errors import LandmarkFileError
from momo_prt.core.files.landmarks import TLMSLandmark, format_tlms, match_to_vertices, parse_landmark_json, parse_tlms, read_tlms, write_tlms


def test_tlms_round_trip_is_float32_rounded(tmp_path):
    lms = [TLMSLandmark("center.nose.tip", (0.1, 123.456789012345), True),
           TLMSLandmark("left.eye.corner_outer", (1e-3, -7.25), False)]
    path = tmp_path / "a.tlms"
    write_tlms(path, lms)
    back = read_tlms(path, 2)
    assert [l.name for l in back] == [l.name for l in lms]
    assert [l.visible for l in back] == [True, False]
    for a, b in zip(lms, back):
        np.testing.assert_array_equal(np.float32(a.point), b.point)
    assert read_tlms(path, 2) == parse_tlms(format_tlms(back), 2)


def test_tlms_3d_visibility_and_blank_lines():
    lms = parse_tlms("a 1 1 2 3\n\n  b 0 4 5 6  \nc 2 0 0 0\n", 3)
    assert [(l.name, l.visible) for l in lms] == [("a", True), ("b", False), ("c", True)]


@pytest.mark.parametrize("text,msg", [("a 1 2\n", "expected"), ("a x 1 2\n", "a.tlms:1"),
                                      ("ok 1 1 2\nbad 1 nan 3\n", ":2: landmark 'bad' has a non-finite")])
def test_tlms_errors_name_file_and_line(tmp_path, text, msg):
    p = tmp_path / "a.tlms"
    p.write_text(text)
    with pytest.raises(LandmarkFileError, match=msg):
        read_tlms(p, 2)


def test_landmark_json():
    lms = parse_landmark_json('[{"id":"x","coordinates":[1,2,3.5],"description":"d"}]')
    assert lms[0].name == "x" and lms[0].point == (1.0, 2.0, 3.5)
    for bad in ('{"a":1}', '[{"id":"x"}]', '[{"id":"x","coordinates":[1,"2",3]}]', "[1,"):
        with pytest.raises(LandmarkFileError):
            parse_landmark_json(bad, "m.h5")


def test_nearest_vertex_matching_with_tolerance():
    pts = np.random.default_rng(0).standard_normal((500, 3))
    query = pts[[3, 77]] + 1e-7
    idx, ok, dist = match_to_vertices(pts, np.vstack([query, [[50.0, 0, 0]]]), 1e-4)
    assert list(idx[:2]) == [3, 77] and list(ok) == [True, True, False]


def test_a_byte_order_mark_does_not_take_the_first_landmark(tmp_path):
    """A TLMS saved by an editor with a UTF-8 byte-order mark keeps its first landmark's name."""
    from momo_prt.core.files.landmarks import read_tlms
    path = tmp_path / "bom.tlms"
    path.write_bytes("\ufeffcenter.nose.tip 1 10 20\nleft.eye.corner_outer 1 30 40\n".encode("utf-8"))
    names = [lm.name for lm in read_tlms(path, 2)]
    assert names == ["center.nose.tip", "left.eye.corner_outer"]

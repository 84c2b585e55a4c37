import json
import warnings

import numpy as np
import pytest

from articap.capture.layout import MOSHPP_SKIN_DISTANCE, Layout, LayoutEntry, combine, load_layout
from articap.capture.stream import MarkerStream
from articap.errors import ArticapError, LayoutError

NATIVE = {"markers": {
    "box_b1": {"entity": "object:box", "part": "base", "position": [0.1, 0.0, 0.0]},
    "box_b2": {"entity": "object:box", "part": "base", "position": [0.0, 0.1, 0.0]},
    "box_m1": {"entity": "object:box", "part": "moving", "position": [0.0, 0.0, 0.1]},
    "R_idx3": {"entity": "hand:right", "vertex": 123, "offset": 0.0095},
    "R_thm3": {"entity": "hand:right", "vertex": 744, "offset": 0.002},
    "C7": {"entity": "body", "vertex": 3832, "offset": 0.012},
}}

# the shape MoSh++/SOMA write (nghorbani/soma support_data/tests/marker_layout.json), trimmed
MOSH = {"markersets": [
    {"distance_from_skin": 0.0095, "indices": {"C7": 3470, "CLAV": 3171, "LFIN": 2174},
     "marker_radius": 0.0095, "template_fname": "template.obj", "type": "body"},
    {"distance_from_skin": 0.005, "indices": {"LIDX3": 2236, "RIDX3": 5697}, "marker_radius": 0.005,
     "type": "finger"},
]}


def _write(tmp_path, spec, name="layout.json"):
    p = tmp_path / name
    p.write_text(json.dumps(spec) if not isinstance(spec, str) else spec)
    return p


def _stream(labels, T=5, rng=None):
    rng = rng or np.random.default_rng(0)
    return MarkerStream(rng.normal(size=(T, len(labels), 3)), labels=labels, rate=100.0,
                        meta={"source": "cap.c3d"})


def test_native_layout_reads_entities_parts_positions_vertices_and_offsets(tmp_path):
    lay = load_layout(_write(tmp_path, NATIVE))
    assert lay.entities() == ("object:box", "hand:right", "body")
    assert lay.labels_for("object:box") == ("box_b1", "box_b2", "box_m1")
    assert lay.labels_for("object:box", part="moving") == ("box_m1",)
    np.testing.assert_array_equal(lay.positions("object:box"), [[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]])
    np.testing.assert_array_equal(lay.vertices("hand:right"), [123, 744])
    np.testing.assert_array_equal(lay.offsets("hand:right"), [0.0095, 0.002])
    assert lay.entry("C7").offset == 0.012 and lay.entry("C7").part is None and lay.meta["format"] == "native"


def test_object_json_becomes_object_entity_named_by_the_file_or_its_folder(tmp_path):
    spec = {"name": "laptop", "parts": {"base": "bottom.obj", "moving": "top.obj"},
            "markers": {"l1": {"part": "base", "position": [0, 0, 0]},
                        "l2": {"part": "moving", "position": [0.2, 0, 0]}}}
    lay = load_layout(_write(tmp_path, spec, "object.json"))
    assert lay.entities() == ("object:laptop",) and lay.entry("l2").part == "moving"
    folder = tmp_path / "box"
    folder.mkdir()
    del spec["name"]
    assert load_layout(_write(folder, spec, "object.json")).entities() == ("object:box",)
    assert load_layout(folder).labels == ("l1", "l2")  # the object folder itself
    (tmp_path / "empty").mkdir()
    with pytest.raises(LayoutError, match="needs exactly one of object.json, subject.json"):
        load_layout(tmp_path / "empty")
    spec["parts"] = {"base": "b.obj"}  # rigid object: a moving marker is an error naming it
    with pytest.raises(LayoutError, match=r"object\.json: marker l2 must name a part among \['base'\]"):
        load_layout(_write(folder, spec, "object.json"))


def test_subject_json_markers_become_hand_entities(tmp_path):
    spec = {"model": {"kind": "open"}, "markers": {
        "L1": {"side": "left", "vertex": 10, "offset": 0.006},
        "R1": {"side": "right", "vertex": 11, "offset": 0.007}}}
    lay = load_layout(_write(tmp_path, spec, "subject.json"))
    assert lay.entities() == ("hand:left", "hand:right")
    assert lay.entry("R1").vertex == 11 and lay.entry("L1").offset == 0.006
    spec["markers"]["R1"]["side"] = "middle"
    with pytest.raises(LayoutError, match="subject.json: marker R1 needs 'side' left or right"):
        load_layout(_write(tmp_path, spec, "subject.json"))


def test_moshpp_layout_loads_as_is_with_body_entity_and_set_types(tmp_path):
    lay = load_layout(_write(tmp_path, MOSH))
    assert lay.entities() == ("body",) and len(lay) == 5
    assert lay.labels_for("body", kind="finger") == ("LIDX3", "RIDX3")
    assert lay.entry("C7").vertex == 3470 and lay.entry("RIDX3").offset == 0.005
    assert lay.meta["surface_model"] == "smplx" and lay.meta["marker_radius"] == {"body": 0.0095, "finger": 0.005}


def test_moshpp_mano_layout_maps_to_the_hand_named_by_set_type_or_side_argument(tmp_path):
    spec = {"surface_model_type": "mano", "markersets": [
        {"type": "finger_left", "indices": {"a": 1, "b": 2}}]}
    lay = load_layout(_write(tmp_path, spec))
    assert lay.entities() == ("hand:left",) and lay.entry("a").offset == MOSHPP_SKIN_DISTANCE
    spec["markersets"][0]["type"] = "finger"
    p = _write(tmp_path, spec)
    with pytest.raises(LayoutError, match="does not say which hand; pass side="):
        load_layout(p)
    assert load_layout(p, side="right").entities() == ("hand:right",)


@pytest.mark.parametrize("spec, message", [
    ("{not json", r"layout\.json: not valid JSON"),
    ([1, 2], "expected a JSON object"),
    ({"foo": 1}, "expected 'markers'"),
    ({"markers": {"m1": {"vertex": 3}}}, "marker m1 has no 'entity'"),
    ({"markers": {"m1": {"entity": "robot", "vertex": 3}}}, "marker m1 has entity 'robot'"),
    ({"markers": {"m1": {"entity": "object:", "part": "base", "position": [0, 0, 0]}}}, "marker m1 has entity"),
    ({"markers": {"m1": {"entity": "hand:left", "vertex": 3.5}}}, "marker m1 needs an integer model 'vertex'"),
    ({"markers": {"m1": {"entity": "hand:left", "offset": 0.002}}}, "marker m1 needs an integer model 'vertex' id, got None"),
    ({"markers": {"m1": {"entity": "hand:left", "vertex": 3}}}, "marker m1 needs 'offset', metres from the skin"),
    ({"markers": {"m1": {"entity": "hand:left", "vertex": -1}}}, "marker m1 has a negative vertex id"),
    ({"markers": {"m1": {"entity": "hand:left", "vertex": 1, "offset": "x"}}}, "marker m1 needs a finite"),
    ({"markers": {"m1": {"entity": "object:box", "part": "lid", "position": [0, 0, 0]}}}, "marker m1 must name a part"),
    ({"markers": {"m1": {"entity": "object:box", "part": "base", "position": [0, 0]}}}, "marker m1 needs a finite 3D"),
    ({"markersets": [{"type": "body", "indices": {"C7": 1}}, {"type": "finger", "indices": {"C7": 2}}]},
     "marker C7 is in two marker sets"),
    ({"markersets": [{"type": "body", "indices": {"C7": "12"}}]}, "marker C7 needs an integer"),
    ({"markersets": [{"type": "body", "indices": {"C7": [1, 2]}}]}, "list of candidate vertices"),
    ({"markersets": [{"type": "body"}]}, r"markersets\[0\] needs 'indices'"),
    ({"markersets": []}, "non-empty list"),
])
def test_malformed_layouts_name_file_and_marker(tmp_path, spec, message):
    with pytest.raises(LayoutError, match=message) as exc:
        load_layout(_write(tmp_path, spec))
    assert str(tmp_path / "layout.json") in str(exc.value) and "\n" not in str(exc.value)


def test_missing_layout_file_is_a_layout_error(tmp_path):
    with pytest.raises(ArticapError, match="no such layout file"):
        load_layout(tmp_path / "nope.json")


def test_check_reports_unknown_labels_and_names_missing_needed_ones(tmp_path):
    lay = load_layout(_write(tmp_path, NATIVE))
    s = _stream(["box_b1", "box_b2", "box_m1", "R_idx3", "R_thm3", "ghost1"])
    with pytest.warns(UserWarning, match=r"1 markers not in layout .*\['ghost1'\]"):
        match = lay.check(s, needed=["object:box", "hand:right"])
    assert match.unknown == ("ghost1",) and match.missing == ("C7",)
    with pytest.raises(LayoutError, match=r"cap\.c3d: the capture lacks markers \['C7'\] that body need"):
        lay.check(s, warn=False)
    with pytest.raises(LayoutError, match="no entity 'hand:left'"):
        lay.check(s, needed=["hand:left"])


def test_select_returns_entity_markers_in_layout_order_with_vicon_prefixes(tmp_path, rng):
    lay = load_layout(_write(tmp_path, NATIVE))
    labels = ["sub:R_thm3", "sub:box_m1", "C7", "sub:box_b1", "sub:R_idx3", "sub:box_b2"]
    s = _stream(labels, rng=rng)
    box = lay.select(s, "object:box")
    assert box.labels == ("box_b1", "box_b2", "box_m1")
    np.testing.assert_array_equal(box.positions, s.positions[:, [3, 5, 1]])
    hand = s.select_entity(lay, "hand:right")
    assert hand.labels == ("R_idx3", "R_thm3")
    np.testing.assert_array_equal(hand.positions, s.positions[:, [4, 0]])
    with pytest.raises(LayoutError, match=r"lacks markers \['R_thm3'\]"):
        lay.select(_stream(["R_idx3"]), "hand:right")


def test_ambiguous_prefixed_labels_do_not_match():
    lay = Layout((LayoutEntry("M1", "body", vertex=1, offset=0.0),))
    with pytest.raises(LayoutError, match=r"lacks markers \['M1'\]"):
        lay.check(_stream(["a:M1", "b:M1"]), warn=False)


def test_combine_joins_layouts_and_rejects_a_repeated_label(tmp_path):
    a = load_layout(_write(tmp_path, NATIVE, "a.json"))
    b = load_layout(_write(tmp_path, MOSH, "b.json"))
    with pytest.raises(LayoutError, match="marker C7 is in both"):
        combine([a, b])
    del MOSH["markersets"][0]["indices"]["C7"]
    try:
        both = combine([a, load_layout(_write(tmp_path, MOSH, "b.json"))])
    finally:
        MOSH["markersets"][0]["indices"]["C7"] = 3470
    assert both.entities() == ("object:box", "hand:right", "body") and len(both) == 10
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert both.check(_stream(list(both.labels))).unknown == ()


def test_match_labels_exact_then_vicon_prefix_then_subject_then_bare():
    from articap.capture.layout import match_labels

    labels = ["box:b1", "lid:b2", "box:b2", "m9", "b3", "hand:b3"]
    got = match_labels(["b1", "b2", "box:m9", "b3", "zz"], labels, subject="box")
    assert got == {"b1": 0, "b2": 2, "box:m9": 3, "b3": 4}   # b3 exact wins over hand:b3; zz absent
    assert "b2" not in match_labels(["b2"], labels)          # two subjects carry b2 and none is named


def test_suggest_labels_considers_case_and_the_vicon_prefix_first():
    from articap.capture.layout import suggest_labels

    labels = ["Box:BOX_B1", "box_b2", "box_b10", "R_IDX1", "Lid:box_b1x"]
    assert suggest_labels("box_b1", labels)[0] == "Box:BOX_B1"          # same name, other case and a prefix
    assert set(suggest_labels("box_b1", labels)[1:]) == {"box_b10", "Lid:box_b1x"}   # then difflib's nearest
    assert suggest_labels("zzz", labels) == []


def test_check_labels_lists_each_absent_marker_with_suggestions_or_allows_them():
    from articap.capture.layout import check_labels

    labels = ["Box:BOX_B1", "box_b2", "box_b3"]
    with pytest.raises(LayoutError, match=r"^cap.c3d: markers of object box absent from the capture: "
                                          r"box_b1 \(closest: Box:BOX_B1, box_b\d, box_b\d\); add --allow-missing"):
        check_labels(["box_b1", "box_b2"], labels, where="cap.c3d", owner="object box")
    assert check_labels(["box_b1", "box_b2"], labels, where="c", owner="o", allow_missing=True) == ["box_b1"]
    assert check_labels(["Box:box_b2"], labels, where="c", owner="o") == []       # prefixed asked, bare found
    assert check_labels(["qq1", "qq2"], labels, where="c", owner="o") == ["qq1", "qq2"]   # nothing shared: caller says

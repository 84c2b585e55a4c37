"""MCAP reader/writer: exact round trips (both schemas), ROS message semantics, bad input."""
import io
import struct
import time

import numpy as np
import pytest

from articap.capture import MarkerStream, read_markers, write_markers
from articap.capture.formats import CaptureWarning
from articap.capture.formats import mcap as mcap_format
from articap.capture.formats.mcap import read_mcap, write_mcap
from articap.capture.formats.ros2_schemas import (
    MOCAP4R2_MARKERS,
    MOCAP4R2_MARKERS_MSGDEF,
    VICON_BRIDGE_MARKERS,
    VICON_BRIDGE_MARKERS_MSGDEF,
)
from articap.errors import ArticapError, CaptureFormatError, MarkerDataError

READER_KEYS = ("source", "mcap_topic", "mcap_schema", "units", "writer")


def random_stream(rng, T=300, M=7, *, residual=True, filled=True, rate=119.88, first_frame=17):
    """A stream with random gaps, one never-seen marker, filled gaps and residuals."""
    pos = rng.normal(scale=0.3, size=(T, M, 3))
    vis = rng.random((T, M)) > 0.15
    vis[:, M // 2] = False                  # a marker never seen
    vis[40:60, 1] = False                   # a long gap
    fill = np.zeros((T, M), bool)
    if filled:
        fill[45:50, 1] = True               # part of it filled by cleaning
    pos[~vis & ~fill] = np.nan
    res = np.where(vis, rng.random((T, M)) * 1e-3, np.nan) if residual else None
    labels = [f"LH{i}" for i in range(M - 1)] + ["Box:top 1"]
    meta = {"subject": "s01", "nested": {"a": [1, 2.5, None], "b": True}, "units_found": "mm"}
    return MarkerStream(pos, vis, labels=labels, rate=rate, first_frame=first_frame, residual=res,
                        filled=fill, meta=meta)


def assert_same_positions(a, b):
    assert np.array_equal(a.positions, b.positions, equal_nan=True)  # bit-exact float64, NaN where missing
    assert np.array_equal(a.visible, b.visible)


def user_meta(stream):
    return {k: v for k, v in stream.meta.items() if k not in READER_KEYS}


# --------------------------------------------------------------------------- round trips
def test_articap_schema_round_trip_is_exact(tmp_path, rng):
    s = random_stream(rng, T=5000)  # more than one chunk of frames
    p = tmp_path / "cap.mcap"
    write_mcap(s, p)
    r = read_mcap(p)
    assert_same_positions(s, r)
    assert np.array_equal(r.filled, s.filled)
    assert np.array_equal(r.residual, s.residual, equal_nan=True)
    assert r.labels == s.labels and r.rate == s.rate and r.first_frame == s.first_frame
    assert user_meta(r) == s.meta
    assert r.meta["source"] == str(p) and r.meta["mcap_schema"] == mcap_format.ARTICAP_SCHEMA
    assert r.meta["units"] == "m" and r.meta["writer"] == "articap"  # the file's, not the stream's


def test_articap_schema_without_residual_or_fill(tmp_path, rng):
    s = random_stream(rng, residual=False, filled=False, first_frame=-5, rate=100.0)
    p = tmp_path / "cap.mcap"
    write_mcap(s, p, topic="/vicon/markers")
    r = read_mcap(p)
    assert_same_positions(s, r)
    assert r.residual is None and not r.filled.any()
    assert r.first_frame == -5 and r.meta["mcap_topic"] == "/vicon/markers"


def test_mocap4r2_round_trip_is_exact_and_keeps_gaps(tmp_path, rng):
    s = random_stream(rng)
    p = tmp_path / "ros.mcap"
    write_mcap(s, p, schema="mocap4r2")
    r = read_mcap(p)
    # a ROS message carries only measured markers: filled samples come back as gaps, no residual
    expect = np.where(s.visible[..., None], s.positions, np.nan)
    assert np.array_equal(r.positions, expect, equal_nan=True)
    assert np.array_equal(r.visible, s.visible)
    assert not r.filled.any() and r.residual is None
    assert r.labels == s.labels  # the never-seen marker keeps its column (articap channel metadata)
    assert r.rate == s.rate and r.first_frame == s.first_frame and r.n_frames == s.n_frames
    assert user_meta(r) == s.meta


def test_mocap4r2_file_decodes_with_the_ros2_reference_reader(tmp_path, rng):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    s = random_stream(rng, T=20, M=3)
    p = tmp_path / "ros.mcap"
    write_mcap(s, p, schema="mocap4r2")
    with open(p, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        decoded = list(reader.iter_decoded_messages())
    assert len(decoded) == 20
    schema, channel, message, msg = decoded[5]
    assert schema.name == "mocap4r2_msgs/msg/Markers" and channel.message_encoding == "cdr"
    assert msg.frame_number == s.first_frame + 5
    seen = np.flatnonzero(s.visible[5])
    assert [m.marker_name for m in msg.markers] == [s.labels[i] for i in seen]
    got = np.array([[m.translation.x, m.translation.y, m.translation.z] for m in msg.markers])
    assert np.array_equal(got, s.positions[5, seen])
    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    assert stamp == pytest.approx((s.first_frame + 5) / s.rate, abs=1e-9)


def test_write_markers_and_read_markers_dispatch_to_mcap(tmp_path, rng):
    s = random_stream(rng, T=50)
    p = write_markers(s, tmp_path / "sub" / "x.mcap", schema="mocap4r2")
    r = read_markers(p)
    assert np.array_equal(r.visible, s.visible)


def test_failed_write_leaves_the_old_file_untouched(tmp_path, rng, monkeypatch):
    s = random_stream(rng, T=30)
    p = tmp_path / "x.mcap"
    write_mcap(s, p)
    before = p.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(mcap_format, "_write_articap", boom)
    with pytest.raises(RuntimeError):
        write_mcap(s.frames(0, 10), p)
    assert p.read_bytes() == before
    assert [q.name for q in tmp_path.iterdir()] == ["x.mcap"]


# --------------------------------------------------------------------------- foreign ROS files
def raw_mcap(path, schema, channel, messages, *, profile=""):
    """Write an MCAP file record by record: schema (name, encoding, data bytes), channel (topic,
    message encoding, metadata dict), messages [(log_time ns, data bytes)]."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile=profile)
        sid = w.register_schema(*schema)
        topic, encoding, metadata = channel
        cid = w.register_channel(topic, encoding, sid, metadata)
        for t, data in messages:
            w.add_message(cid, log_time=t, data=data, publish_time=0)
        w.finish()
    return path


def ros_file(path, schema_name, msgdef, messages, topic="/markers", extra=()):
    """Write CDR messages [(t_ns, dict)] like a ROS 2 recorder (no articap metadata)."""
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        sch = w.register_msgdef(schema_name, msgdef)
        for t, msg in messages:
            w.write_message(topic, sch, msg, log_time=t, publish_time=t)
        for name, text, top, msgs in extra:
            s2 = w.register_msgdef(name, text)
            for t, msg in msgs:
                w.write_message(top, s2, msg, log_time=t, publish_time=t)
        w.finish()
    return path


def m4_msg(t_ns, frame, markers, *, id_type=0):
    return {"header": {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}, "frame_id": "map"},
            "frame_number": frame,
            "markers": [{"id_type": id_type, "marker_index": i, "marker_name": n,
                         "translation": {"x": x, "y": y, "z": z}} for i, n, (x, y, z) in markers]}


def test_mocap4r2_timestamps_become_frames_with_gaps(tmp_path):
    rate = 120.0
    t0 = 1_700_000_000 * 10**9
    rng = np.random.default_rng(7)
    msgs = []
    truth = {}
    for k in range(40):
        if k in (10, 11, 25):               # dropped messages
            continue
        jitter = int(rng.integers(-500_000, 500_000))  # +-0.5 ms clock jitter
        t = t0 + round(k * 1e9 / rate) + jitter
        mk = [(0, "A", (k * 0.01, 0.5, 1.0)), (1, "B", (0.1, k * 0.02, 0.3))]
        if k % 7 == 3:                      # B missing from this message
            mk = mk[:1]
        truth[k] = dict((n, p) for _, n, p in mk)
        msgs.append((t, m4_msg(t, 5000 + k, mk)))
    p = ros_file(tmp_path / "r.mcap", MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF, msgs)
    s = read_mcap(p)
    assert s.rate == 120.0                  # median step, snapped to whole Hz
    assert s.first_frame == 5000 and s.n_frames == 40 and s.labels == ("A", "B")
    for k in range(40):
        for j, lab in enumerate("AB"):
            if k in truth and lab in truth[k]:
                assert s.visible[k, j] and np.array_equal(s.positions[k, j], truth[k][lab])
            else:
                assert not s.visible[k, j] and np.isnan(s.positions[k, j]).all()
    assert 0 < s.meta["mcap_timestamp_jitter_frames"] < 0.1
    assert s.meta["mcap_frame_number_mismatches"] == 0


def test_mocap4r2_rate_argument_and_index_labels(tmp_path):
    t0 = 10**9
    msgs = [(t0 + k * 10_000_000, m4_msg(t0 + k * 10_000_000, k, [(7, "", (1.0, 2.0, 3.0))], id_type=1))
            for k in range(0, 10, 2)]       # every other frame at 100 Hz
    p = ros_file(tmp_path / "r.mcap", MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF, msgs)
    s = read_mcap(p, rate=100.0)
    assert s.labels == ("M007",) and s.n_frames == 9 and s.rate == 100.0
    assert s.visible[:, 0].tolist() == [True, False] * 4 + [True]
    assert s.meta["mcap_frame_number_mismatches"] == 0  # frame_number steps by 2 like the rows
    guessed = read_mcap(p)                   # without rate=: the median step, 50 Hz...
    assert guessed.rate == 50.0 and guessed.meta["mcap_frame_number_mismatches"] == 4  # ...which they flag


def test_vicon_bridge_millimetres_occlusion_and_labels(tmp_path):
    def msg(t, k, markers):
        return {"header": {"stamp": {"sec": 1, "nanosec": t}, "frame_id": "world"}, "frame_number": k,
                "markers": [{"marker_name": m, "subject_name": s, "segment_name": "root",
                             "translation": {"x": x, "y": y, "z": z}, "occluded": occ}
                            for s, m, (x, y, z), occ in markers]}

    msgs = [(10**9 + k * 10_000_000, msg(k * 10_000_000, k, [
        ("box", "top1", (1000.0 + k, 2000.0, -500.0), False),
        ("hand", "wrist", (10.0, 20.0, 30.0), k == 2)])) for k in range(5)]
    p = ros_file(tmp_path / "v.mcap", VICON_BRIDGE_MARKERS, VICON_BRIDGE_MARKERS_MSGDEF, msgs)
    s = read_mcap(p)
    assert s.labels == ("top1", "wrist") and s.rate == 100.0
    np.testing.assert_allclose(s.positions[3, 0], [1.003, 2.0, -0.5], rtol=0, atol=1e-12)  # mm -> m
    assert s.visible[:, 1].tolist() == [True, True, False, True, True]  # occluded -> gap

    msgs = [(10**9 + k * 10_000_000, msg(k * 10_000_000, k, [
        ("box", "m1", (1.0, 2.0, 3.0), False), ("lid", "m1", (4.0, 5.0, 6.0), False)])) for k in range(3)]
    s = read_mcap(ros_file(tmp_path / "v2.mcap", VICON_BRIDGE_MARKERS, VICON_BRIDGE_MARKERS_MSGDEF, msgs))
    assert s.labels == ("box:m1", "lid:m1")  # same marker name in two subjects: qualified


def test_identical_repeated_message_is_merged_but_conflict_is_an_error(tmp_path):
    def msgs(x2):
        base = [(10**9 + k * 10**7, m4_msg(10**9 + k * 10**7, k, [(0, "A", (float(k), 0.0, 0.0))]))
                for k in range(5)]
        return base + [(10**9 + 2 * 10**7, m4_msg(10**9 + 2 * 10**7, 2, [(0, "A", (x2, 0.0, 0.0))]))]

    s = read_mcap(ros_file(tmp_path / "a.mcap", MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF, msgs(2.0)))
    assert s.n_frames == 5 and s.positions[2, 0, 0] == 2.0
    p = ros_file(tmp_path / "b.mcap", MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF, msgs(9.0))
    with pytest.raises(MarkerDataError, match=r"b\.mcap: two messages fall on frame row 2 .*different markers"):
        read_mcap(p)


def test_duplicate_label_in_one_message_is_an_error(tmp_path):
    msgs = [(10**9 + k * 10**7, m4_msg(10**9 + k * 10**7, k, [(0, "A", (0.0, 0.0, 0.0)),
                                                              (1, "A", (1.0, 0.0, 0.0))])) for k in range(3)]
    p = ros_file(tmp_path / "d.mcap", MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF, msgs)
    with pytest.raises(MarkerDataError, match=r"d\.mcap: duplicate marker labels \['A'\]"):
        read_mcap(p)


def test_zero_markers_is_an_error_but_markers_never_seen_are_a_capture(tmp_path):
    msgs = [(10**9 + k * 10**7, m4_msg(10**9 + k * 10**7, k, [])) for k in range(3)]
    p = ros_file(tmp_path / "z.mcap", MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF, msgs)
    with pytest.raises(MarkerDataError, match=r"z\.mcap: zero markers"):
        read_mcap(p)
    nan = float("nan")
    msgs = [(10**9 + k * 10**7, m4_msg(10**9 + k * 10**7, k, [(0, "A", (nan, nan, nan))])) for k in range(3)]
    p = ros_file(tmp_path / "n.mcap", MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF, msgs)
    with pytest.warns(CaptureWarning, match=r"n\.mcap: no marker is seen in any frame on /markers"):
        s = read_mcap(p)
    assert s.labels == ("A",) and s.n_frames == 3 and not s.visible.any()


def test_articap_file_of_a_stream_never_seen_round_trips_with_a_warning(tmp_path):
    p = tmp_path / "empty.mcap"
    write_mcap(MarkerStream(np.full((4, 2, 3), np.nan), labels=["a", "b"], rate=50.0), p)
    with pytest.warns(CaptureWarning, match="empty.mcap: no marker is seen"):
        s = read_mcap(p)
    assert (s.n_frames, s.labels, s.first_frame) == (4, ("a", "b"), 1)


POINTCLOUD2_MSGDEF = """std_msgs/Header header
uint32 height
uint32 width
PointField[] fields
bool is_bigendian
uint32 point_step
uint32 row_step
uint8[] data
bool is_dense
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: sensor_msgs/PointField
uint8 INT8=1
uint8 FLOAT32=7
string name
uint32 offset
uint8 datatype
uint32 count
"""


def cloud_msg(t):
    return {"header": {"stamp": {"sec": 1, "nanosec": t}, "frame_id": "w"}, "height": 1, "width": 0,
            "fields": [], "is_bigendian": False, "point_step": 12, "row_step": 0, "data": b"", "is_dense": True}


def cloud_points_msg(t_ns, pts, *, dtype="<f4", shuffle=None):
    """A PointCloud2 message of points (n, 3) metres, x y z fields of `dtype` after a 4-byte intensity field."""
    pts = np.asarray(pts, float)
    if shuffle is not None:
        pts = pts[shuffle.permutation(len(pts))]
    code = {"f4": 7, "f8": 8}[dtype[1:]]
    size = np.dtype(dtype).itemsize
    rec = np.zeros(len(pts), np.dtype({"names": ["i", "x", "y", "z"], "formats": ["<u4", dtype, dtype, dtype],
                                       "offsets": [0, 4, 4 + size, 4 + 2 * size], "itemsize": 4 + 3 * size}))
    rec["x"], rec["y"], rec["z"] = pts.T
    return {"header": {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}, "frame_id": "world"},
            "height": 1, "width": len(pts),
            "fields": [{"name": n, "offset": o, "datatype": c, "count": 1}
                       for n, o, c in (("intensity", 0, 6), ("x", 4, code), ("y", 4 + size, code),
                                       ("z", 4 + 2 * size, code))],
            "is_bigendian": dtype[0] == ">", "point_step": 4 + 3 * size, "row_step": (4 + 3 * size) * len(pts),
            "data": rec.tobytes(), "is_dense": True}


def test_point_cloud_topic_reads_as_anonymous_trajectories(tmp_path, rng):
    """A ROS 2 Vicon bridge's /vicon/markers: points in no order, no names -> `*N` trajectories, linked frame to
    frame, at the positions written (float32)."""
    T = 12
    a = np.array([[0.1, 0.2, 0.3], [0.15, 0.2, 0.3], [0.5, 0.1, 0.9]])
    traj = a[None] + np.arange(T)[:, None, None] * np.array([0.002, 0.0, 0.001])
    msgs = []
    for k in range(T):
        pts = traj[k] if k != 5 else traj[k, :2]         # the third point unseen at frame 5
        msgs.append((10**9 + k * 10**7, cloud_points_msg(10**9 + k * 10**7, pts, shuffle=rng)))
    p = ros_file(tmp_path / "pc.mcap", "sensor_msgs/msg/PointCloud2", POINTCLOUD2_MSGDEF, msgs, topic="/vicon/markers")
    s = read_mcap(p)
    assert s.meta["mcap_topic"] == "/vicon/markers" and s.rate == 100.0 and s.n_frames == T
    assert all(lab.startswith("*") for lab in s.labels) and s.visible.sum() == 3 * T - 1
    for m in range(3):   # each true trajectory is in one column before its gap (and in one after it)
        d = np.linalg.norm(s.positions[:5] - traj[:5, m][:, None], axis=-1)
        col = np.nanargmin(d[0])
        assert np.nanmax(d[:, col]) < 1e-6   # metres (float32)
    # big-endian float64 fields, written by another driver
    p2 = ros_file(tmp_path / "pc2.mcap", "sensor_msgs/msg/PointCloud2", POINTCLOUD2_MSGDEF,
                  [(10**9 + k * 10**7, cloud_points_msg(10**9 + k * 10**7, traj[k], dtype=">f8")) for k in range(T)])
    s2 = read_mcap(p2)
    np.testing.assert_allclose(np.sort(s2.positions[3, :, 0]), np.sort(traj[3, :, 0]), atol=1e-12)


def test_point_cloud_without_xyz_is_a_clear_error(tmp_path):
    p = ros_file(tmp_path / "pc.mcap", "sensor_msgs/msg/PointCloud2", POINTCLOUD2_MSGDEF,
                 [(10**9, cloud_msg(0))], topic="/vicon/markers")
    with pytest.raises(CaptureFormatError, match=r"pc\.mcap: sensor_msgs/msg/PointCloud2 message 0 does not hold "
                                                 r"Markers.*no x, y, z fields"):
        read_mcap(p)


def test_several_marker_topics_need_topic_and_list_them(tmp_path):
    msgs = [(10**9 + k * 10**7, m4_msg(10**9 + k * 10**7, k, [(0, "A", (float(k), 0.0, 0.0))])) for k in range(3)]
    p = ros_file(tmp_path / "two.mcap", MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF, msgs, topic="/a",
                 extra=[(MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF, "/b", msgs),
                        ("sensor_msgs/msg/PointCloud2", POINTCLOUD2_MSGDEF, "/cloud", [(10**9, cloud_msg(0))])])
    with pytest.raises(CaptureFormatError, match=r"two\.mcap: several marker topics: /a .*/b .*topic="):
        read_mcap(p)
    assert read_mcap(p, topic="/b").meta["mcap_topic"] == "/b"
    with pytest.raises(CaptureFormatError, match=r"no topic '/c'; topics: /a"):
        read_mcap(p, topic="/c")
    with pytest.raises(CaptureFormatError, match="no x, y, z fields"):   # an empty cloud of no fields
        read_mcap(p, topic="/cloud")
    # and from the command line, which the error message points to
    from articap.pipelines.cli import main

    assert main(["info", str(p), "--topic", "/b", "--json"]) == 0
    (tmp_path / "x.c3d").write_bytes(b"x")
    with pytest.raises(CaptureFormatError, match="x.c3d: a topic .* applies to MCAP files only"):
        read_markers(tmp_path / "x.c3d", topic="/b")


def test_file_without_marker_topic_lists_its_topics(tmp_path):
    p = raw_mcap(tmp_path / "o.mcap", ("foo/Bar", "jsonschema", b"{}"), ("/imu", "json", {}), [(1, b"{}")])
    with pytest.raises(CaptureFormatError, match=r"o\.mcap: no marker topic .*topics: /imu \(foo/Bar\)"):
        read_mcap(p)


def test_recorded_rate_must_agree_with_rate_argument(tmp_path, rng):
    p = tmp_path / "x.mcap"
    write_mcap(random_stream(rng, T=20), p)
    with pytest.raises(MarkerDataError, match=r"x\.mcap: the file records a rate of 119.88 Hz"):
        read_mcap(p, rate=100)
    assert read_mcap(p, rate=119.88).rate == 119.88


# --------------------------------------------------------------------------- bad files
def test_a_c3d_renamed_mcap_says_it_looks_like_a_c3d_file(tmp_path, rng):
    from articap.capture.formats.c3d import write_c3d

    write_c3d(random_stream(rng, T=10), tmp_path / "take.c3d")
    (tmp_path / "take.mcap").write_bytes((tmp_path / "take.c3d").read_bytes())
    with pytest.raises(CaptureFormatError, match=r"^\S*take\.mcap: not an MCAP file \(it starts like a C3D file\)$"):
        read_mcap(tmp_path / "take.mcap")


def test_empty_missing_and_wrong_extension(tmp_path, rng):
    (tmp_path / "e.mcap").write_bytes(b"")
    with pytest.raises(CaptureFormatError, match=r"e\.mcap: empty file"):
        read_mcap(tmp_path / "e.mcap")
    with pytest.raises(CaptureFormatError, match=r"nope\.mcap: no such file"):
        read_mcap(tmp_path / "nope.mcap")
    write_mcap(random_stream(rng, T=10), tmp_path / "x.mcap")
    (tmp_path / "x.bag").write_bytes((tmp_path / "x.mcap").read_bytes())
    with pytest.raises(CaptureFormatError, match=r"x\.bag: not an MCAP file name"):
        read_mcap(tmp_path / "x.bag")
    with pytest.raises(CaptureFormatError, match=r"y\.txt: an MCAP file must end in \.mcap"):
        write_mcap(random_stream(rng, T=10), tmp_path / "y.txt")
    (tmp_path / "t.mcap").write_text("hello, not mcap at all")
    with pytest.raises(CaptureFormatError, match=r"t\.mcap: not an MCAP file \(bad magic"):
        read_mcap(tmp_path / "t.mcap")


def test_write_refuses_empty_streams_and_unknown_schema(tmp_path):
    with pytest.raises(MarkerDataError, match="zero markers"):
        write_mcap(MarkerStream(np.zeros((5, 0, 3))), tmp_path / "a.mcap")
    with pytest.raises(MarkerDataError, match="zero frames"):
        write_mcap(MarkerStream(np.zeros((0, 2, 3))), tmp_path / "a.mcap")
    with pytest.raises(CaptureFormatError, match="unknown MCAP schema 'ros1'"):
        write_mcap(MarkerStream(np.zeros((5, 2, 3))), tmp_path / "a.mcap", schema="ros1")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("schema", ["articap", "mocap4r2"])
def test_truncated_files_are_errors_at_every_cut(tmp_path, rng, schema):
    p = tmp_path / "full.mcap"
    write_mcap(random_stream(rng, T=40, M=4), p, schema=schema)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    for n in sorted(set(np.linspace(1, len(data) - 1, 60).astype(int).tolist())):
        cut.write_bytes(data[:n])
        with pytest.raises(CaptureFormatError, match=r"cut\.mcap: (truncated|not an MCAP)"):
            read_mcap(cut)


def test_corrupt_bytes_in_a_chunk_fail_the_crc(tmp_path, rng):
    p = tmp_path / "c.mcap"
    write_mcap(random_stream(rng, T=200, M=4), p)
    data = bytearray(p.read_bytes())
    data[len(data) // 3] ^= 0xFF            # inside the compressed chunk
    p.write_bytes(bytes(data))
    with pytest.raises(CaptureFormatError, match=r"c\.mcap: corrupt"):
        read_mcap(p)


def test_fuzzed_files_raise_only_articap_errors(tmp_path):
    """Seeded byte mutations of both schemas and a ROS 1 file (about two seconds): the original data or
    an ArticapError naming the file, never another exception nor silently different data."""
    rng = np.random.default_rng(2024)
    seeds = []
    for schema in ("articap", "mocap4r2"):
        p = tmp_path / f"seed_{schema}.mcap"
        write_mcap(random_stream(rng, T=30, M=3), p, schema=schema)
        seeds.append(p.read_bytes())
    seeds.append(write_ros1_vicon(tmp_path / "seed_ros1.mcap").read_bytes())
    originals = [read_mcap(tmp_path / f"seed_{k}.mcap") for k in ("articap", "mocap4r2", "ros1")]
    target = tmp_path / "fuzz.mcap"
    deadline = time.perf_counter() + 2.0
    n = errors = 0
    while time.perf_counter() < deadline:
        data = bytearray(seeds[n % len(seeds)])
        for _ in range(int(rng.integers(1, 6))):
            kind = rng.integers(3)
            i = int(rng.integers(len(data)))
            if kind == 0:
                data[i] = int(rng.integers(256))
            elif kind == 1:
                del data[i:i + int(rng.integers(1, 16))]
            else:
                data[i:i] = rng.bytes(int(rng.integers(1, 16)))
        target.write_bytes(bytes(data))
        try:
            s = read_mcap(target)  # a mutation outside the CRC-checked data: the same data
            o = originals[n % len(seeds)]
            assert np.array_equal(s.positions, o.positions, equal_nan=True) and s.labels == o.labels
        except ArticapError as exc:
            assert str(target) in str(exc) and "\n" not in str(exc)
            errors += 1
        n += 1
    assert n > 50 and errors > 0


# --------------------------------------------------------------------------- fast CDR codec vs mcap_ros2
def _mcap_ros2_cdr(messages):
    """[(raw CDR bytes, decoded message)] of Markers dicts, by mcap-ros2-support's public writer and
    DecoderFactory (the slow, obvious reference)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    schema = w.register_msgdef(MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF)
    for k, msg in enumerate(messages):
        w.write_message("/m", schema, msg, log_time=k, publish_time=k)
    w.finish()
    buf.seek(0)
    factory = DecoderFactory()
    return [(m.data, factory.decoder_for(c.message_encoding, sch)(m.data))
            for sch, c, m in make_reader(buf).iter_messages()]


def test_fast_cdr_codec_matches_mcap_ros2_byte_for_byte():
    from articap.capture.formats import cdr_markers as cdr

    rng = np.random.default_rng(99)
    labels = ["A", "bc", "Box:top", "ΔLH-ünï", "x" * 9, "RTHUMB", "a1b"]
    prefixes = cdr.MarkerPrefixes(labels, 2)
    cases, dicts = [], []
    for trial in range(60):
        fid = "w" * int(rng.integers(0, 9))
        idx = sorted(rng.choice(len(labels), size=int(rng.integers(0, len(labels) + 1)), replace=False).tolist())
        xyz = rng.normal(size=(len(idx), 3))
        sec, nsec, fn = int(rng.integers(0, 2**31)), int(rng.integers(0, 10**9)), int(rng.integers(0, 2**32))
        cases.append(cdr.encode(prefixes, sec, nsec, fid.encode(), fn, idx, xyz))
        dicts.append({"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": fid}, "frame_number": fn,
                      "markers": [{"id_type": 2, "marker_index": i, "marker_name": labels[i],
                                   "translation": {"x": p[0], "y": p[1], "z": p[2]}}
                                  for i, p in zip(idx, xyz.tolist())]})
    for fast, (ref, msg) in zip(cases, _mcap_ros2_cdr(dicts)):
        assert fast == ref
        s2, n2, f2, keys, got = cdr.decode(ref)
        assert (s2, n2, f2) == (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.frame_number)
        assert keys == [(m.id_type, m.marker_index, m.marker_name.encode()) for m in msg.markers]
        assert np.array_equal(got, np.array([[m.translation.x, m.translation.y, m.translation.z]
                                             for m in msg.markers]).reshape(-1, 3))


def test_marker_decoder_factory_plugs_into_mcaps_reader(tmp_path, rng):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from articap.capture.formats.mcap import MarkerDecoderFactory, MarkerFrame

    s = random_stream(rng, T=12, M=3)
    p = tmp_path / "ros.mcap"
    write_mcap(s, p, schema="mocap4r2")
    v = ros_file(tmp_path / "v.mcap", VICON_BRIDGE_MARKERS, VICON_BRIDGE_MARKERS_MSGDEF,
                 [(10**9, {"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "w"}, "frame_number": 3,
                           "markers": [{"marker_name": "m", "subject_name": "s", "segment_name": "r",
                                        "translation": {"x": 1.0, "y": 2.0, "z": 3.0}, "occluded": False}]})])
    factories = [MarkerDecoderFactory(), DecoderFactory()]
    with open(p, "rb") as f:
        decoded = [d.decoded_message for d in make_reader(f, decoder_factories=factories).iter_decoded_messages()]
    assert all(isinstance(m, MarkerFrame) for m in decoded) and len(decoded) == 12
    seen = np.flatnonzero(s.visible[5])
    assert decoded[5].frame_number == s.first_frame + 5 and [k[1] for k in decoded[5].keys] == seen.tolist()
    assert np.array_equal(decoded[5].xyz, s.positions[5, seen])
    with open(v, "rb") as f:  # a schema articap does not decode itself: the next factory does
        (d,) = make_reader(f, decoder_factories=factories).iter_decoded_messages()
    assert not isinstance(d.decoded_message, MarkerFrame) and d.decoded_message.markers[0].translation.z == 3.0
    assert read_mcap(v, rate=100.0).positions[0, 0].tolist() == [0.001, 0.002, 0.003]   # mm -> m


def test_articap_imports_no_private_module_of_another_package():
    import re
    from pathlib import Path

    root = Path(mcap_format.__file__).resolve().parents[2]
    sources = [*root.glob("capture/formats/*.py"), root / "bench" / "bench_mcap.py", Path(__file__)]
    private = re.compile(r"^\s*(from|import)\s+(mcap\w*|c3d|ezc3d)\.(\w+\.)*_\w", re.M)
    assert [str(f) for f in sources if private.search(f.read_text())] == []


def test_schema_layout_check_accepts_rosbag2_comments_and_rejects_other_layouts():
    from articap.capture.formats import cdr_markers as cdr

    commented = MOCAP4R2_MARKERS_MSGDEF.replace("uint32 frame_number", "uint32 frame_number  # Vicon frame") \
        .replace("int8 USE_NAME=0", "# A marker\nint8 USE_NAME = 0")
    assert cdr.layout_matches(commented)
    old = MOCAP4R2_MARKERS_MSGDEF.replace("int32 marker_index", "int64 marker_index")
    assert not cdr.layout_matches(old)


def test_other_mocap4r2_layout_is_read_with_the_generic_decoder(tmp_path):
    old = MOCAP4R2_MARKERS_MSGDEF.replace("int8 id_type\nint32 marker_index\nstring marker_name\n", "int64 index\n") \
        .replace("int8 USE_NAME=0\nint8 USE_INDEX=1\nint8 USE_BOTH=2\n", "")
    msgs = [(10**9 + k * 10**7, {"header": {"stamp": {"sec": 1, "nanosec": k * 10**7}, "frame_id": ""},
                                 "frame_number": k, "markers": [{"index": 4, "translation": {"x": 1.0, "y": 2.0,
                                                                                             "z": float(k)}}]})
            for k in range(4)]
    s = read_mcap(ros_file(tmp_path / "old.mcap", "mocap_msgs/msg/Markers", old, msgs))
    assert s.labels == ("M004",) and s.positions[3, 0].tolist() == [1.0, 2.0, 3.0]


def ros1_string(s):
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def ros1_vicon_message(k, markers, quality=False):
    """ROS 1 serialisation of vicon_bridge/Markers, by hand from the ROS 1 wire format."""
    out = struct.pack("<III", k, 1_600_000_000, k * 10_000_000) + ros1_string("world")
    out += struct.pack("<II", 1000 + k, len(markers))
    for subject, name, xyz, occluded in markers:
        out += ros1_string(name) + ros1_string(subject) + ros1_string("seg") + struct.pack("<ddd?", *xyz, occluded)
        if quality:
            out += struct.pack("<d", 0.5)
    return out


def write_ros1_vicon(p, quality=False):
    from mcap.writer import Writer

    from articap.capture.formats.ros2_schemas import VICON_BRIDGE_MARKERS_ROS1_MSGDEF

    msgdef = VICON_BRIDGE_MARKERS_ROS1_MSGDEF
    if quality:
        msgdef = msgdef.replace("bool occluded\n", "bool occluded\nfloat64 quality\n")
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros1")
        sid = w.register_schema("vicon_bridge/Markers", "ros1msg", msgdef.encode())
        cid = w.register_channel("/vicon/markers", "ros1", sid)
        for k in range(6):
            if k == 3:
                continue  # a dropped message
            data = ros1_vicon_message(k, [("box", "top1", (1000.0, -20.5, 3.25 * k), False),
                                          ("hand", "RTHUMB", (1.0, 2.0, 3.0), k == 4)], quality)
            t = 1_600_000_000 * 10**9 + k * 10_000_000
            w.add_message(cid, log_time=t, data=data, publish_time=t)
        w.finish()
    return p


@pytest.mark.parametrize("quality", [False, True])
def test_vicon_bridge_ros1_bag_converted_to_mcap(tmp_path, quality):
    s = read_mcap(write_ros1_vicon(tmp_path / "ros1.mcap", quality))
    assert s.labels == ("top1", "RTHUMB") and s.rate == 100.0 and s.first_frame == 1000 and s.n_frames == 6
    assert s.visible.tolist() == [[True, True]] * 3 + [[False, False], [True, False], [True, True]]
    assert s.positions[5, 0].tolist() == [1.0, -0.0205, 0.01625]  # mm -> m, exact for these values
    assert s.meta["mcap_schema"] == "vicon_bridge/Markers"


def big_endian_markers_cdr(sec, nsec, frame, markers):
    """A mocap4r2 Markers message in big-endian CDR (encapsulation 0x0000), built by hand."""
    out = bytearray(b"\x00\x00\x00\x00")

    def align(n):
        out.extend(b"\0" * ((-(len(out) - 4)) % n))

    def string(s):
        b = s.encode() + b"\0"
        align(4)
        out.extend(struct.pack(">I", len(b)) + b)

    align(4)
    out.extend(struct.pack(">iI", sec, nsec))
    string("map")
    align(4)
    out.extend(struct.pack(">II", frame, len(markers)))
    for idx, name, xyz in markers:
        out.extend(struct.pack(">b", 0))
        align(4)
        out.extend(struct.pack(">i", idx))
        string(name)
        align(8)
        out.extend(struct.pack(">3d", *xyz))
    return bytes(out)


def test_big_endian_cdr_is_read_by_the_fast_decoder_as_by_mcap_ros2(tmp_path, monkeypatch):
    messages = [(5 * 10**9 + k * 10**7, big_endian_markers_cdr(5, k * 10_000_000, k, [(0, "Abc", (1.5, -2.0, 0.25 * k))]))
                for k in range(4)]
    p = raw_mcap(tmp_path / "be.mcap", (MOCAP4R2_MARKERS, "ros2msg", MOCAP4R2_MARKERS_MSGDEF.encode()),
                 ("/markers", "cdr", {}), messages, profile="ros2")
    s = read_mcap(p, rate=np.int64(100))
    assert s.labels == ("Abc",) and s.positions[:, 0].tolist() == [[1.5, -2.0, 0.25 * k] for k in range(4)]
    monkeypatch.setattr(mcap_format._cdr, "layout_matches", lambda text: False)  # mcap_ros2's decoder
    assert np.array_equal(read_mcap(p, rate=100).positions, s.positions)


@pytest.mark.parametrize("name", ["Vicon.c3d", "BTS.c3d"])
def test_real_c3d_through_both_mcap_schemas_and_back(tmp_path, name):
    """Real Vicon / BTS captures (51 and 22 markers, 1% and 52% gaps): C3D -> MCAP -> C3D exact."""
    pytest.importorskip("articap.capture.formats.c3d", reason="articap.capture.formats.c3d (the C3D reader) is not in this tree")
    from conftest import shared_data

    src = read_markers(shared_data("c3d", name))
    for schema in ("articap", "mocap4r2"):
        r = read_markers(write_markers(src, tmp_path / f"{schema}.mcap", schema=schema))
        assert np.array_equal(r.visible, src.visible) and r.labels == src.labels
        assert np.array_equal(r.positions[r.visible], src.positions[src.visible])
        assert r.rate == src.rate and r.first_frame == src.first_frame
    assert np.array_equal(r.positions, src.positions, equal_nan=True) or src.filled.any()
    back = read_markers(write_markers(r, tmp_path / "back.c3d"))
    assert np.array_equal(back.visible, src.visible)
    np.testing.assert_array_equal(back.positions[back.visible], src.positions[src.visible])


@pytest.mark.parametrize("schema", ["articap", "mocap4r2"])
def test_recording_stopped_before_its_first_message_says_zero_frames(tmp_path, schema):
    from mcap.reader import make_reader
    from mcap.writer import Writer

    one = tmp_path / "one.mcap"
    write_mcap(MarkerStream(np.zeros((1, 2, 3)), labels=["a", "b"], rate=100.0), one, schema=schema)
    with open(one, "rb") as f:
        summary = make_reader(f).get_summary()
    empty = tmp_path / "empty.mcap"
    with open(empty, "wb") as f:     # same schema and channel, no message: they exist only in the summary
        w = Writer(f)
        w.start()
        for s in summary.schemas.values():
            w.register_schema(s.name, s.encoding, s.data)
        for c in summary.channels.values():
            w.register_channel(c.topic, c.message_encoding, c.schema_id, c.metadata)
        w.finish()
    with pytest.raises(MarkerDataError, match="empty.mcap: topic '/markers' has no messages: the recording holds zero frames"):
        read_mcap(empty)


def test_single_ros_message_without_a_rate_says_why_the_rate_is_unknown(tmp_path):
    msgs = [(10**9, m4_msg(10**9, 0, [(0, "A", (0.1, 0.0, 0.0))]))]
    p = ros_file(tmp_path / "one.mcap", MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF, msgs, topic="/markers")
    with pytest.raises(MarkerDataError, match=r"one\.mcap: cannot infer the frame rate .*a single frame"):
        read_mcap(p)
    s = read_mcap(p, rate=100.0)
    assert s.n_frames == 1 and s.rate == 100.0


# --------------------------------------------------------------------------- bugs are not "corrupt file"
def test_a_bug_inside_the_mcap_scan_escapes_as_itself(tmp_path, rng, monkeypatch):
    p = tmp_path / "a.mcap"
    write_mcap(random_stream(rng, T=20), p)

    def bug(*args):
        raise ZeroDivisionError("a bug in articap")

    monkeypatch.setattr(mcap_format, "_readable", bug)  # called inside the guarded mcap parse
    with pytest.raises(ZeroDivisionError, match="a bug in articap"):
        read_mcap(p)


@pytest.mark.parametrize("where", ["_cdr.decode", "_marker_fields"])
def test_a_bug_inside_message_decoding_escapes_as_itself(tmp_path, rng, monkeypatch, where):
    p = tmp_path / "m.mcap"
    write_mcap(random_stream(rng, T=20), p, schema="mocap4r2")

    def bug(*args):
        raise ZeroDivisionError("a bug in articap")

    if where == "_cdr.decode":
        monkeypatch.setattr(mcap_format._cdr, "decode", bug)
    else:  # the generic (mcap_ros2) decoder, then our field extraction
        monkeypatch.setattr(mcap_format._cdr, "layout_matches", lambda text: False)
        monkeypatch.setattr(mcap_format, "_marker_fields", bug)
    with pytest.raises(ZeroDivisionError, match="a bug in articap"):
        read_mcap(p)


def test_a_visible_marker_without_a_position_in_an_articap_chunk_is_a_format_error(tmp_path):
    s = MarkerStream(np.ones((2, 1, 3)), labels=["a"], rate=100.0)
    p = tmp_path / "nan.mcap"
    pos = np.ones((2, 1, 3))
    pos[1, 0, 2] = np.nan
    chunk = mcap_format._HEAD.pack(b"ACM1", 1, 0, 0, 2, 1) + pos.tobytes() + np.packbits([1, 1]).tobytes()
    raw_mcap(p, (mcap_format.ARTICAP_SCHEMA, mcap_format.ARTICAP_ENCODING, b""),
             ("/m", mcap_format.ARTICAP_ENCODING, mcap_format._stream_metadata(s)), [(0, chunk)])
    with pytest.raises(CaptureFormatError, match=r"nan\.mcap: corrupt articap chunk: marker a is visible at frame row 1"):
        read_mcap(p)


def test_articap_files_carry_the_schema_specification(tmp_path, rng):
    from mcap.reader import make_reader

    p = tmp_path / "s.mcap"
    write_mcap(random_stream(rng, T=10), p)
    with open(p, "rb") as f:
        (schema,) = make_reader(f).get_summary().schemas.values()
    assert schema.data.decode() == mcap_format.ARTICAP_SCHEMA_TEXT and "ACM1" in schema.data.decode()


def test_cdr_layout_check_has_no_try_a_bug_escapes(monkeypatch):
    from articap.capture.formats import cdr_markers as cdr

    assert not cdr.layout_matches("\x00\xff garbage ===\nMSG:")

    def bug(text):
        raise ZeroDivisionError("a bug in articap")

    monkeypatch.setattr(cdr, "_normalise", bug)
    with pytest.raises(ZeroDivisionError):
        cdr.layout_matches(MOCAP4R2_MARKERS_MSGDEF)


def test_vicon_receiver_marker_positions_read_in_millimetres(tmp_path):
    """vicon_receiver's MarkerPositions (a ROS 2 Vicon receiver's `vicon/<subject>/markers`): float32 millimetres,
    named markers, `occluded` ones gaps."""
    from articap.capture.formats.ros2_schemas import VICON_RECEIVER_MARKERS, VICON_RECEIVER_MARKERS_MSGDEF

    def msg(k):
        t = 10**9 + k * 10**7
        mk = [{"x_trans": 100.0 + k, "y_trans": 200.0, "z_trans": 300.0, "marker_name": "a", "subject_name": "S",
               "segment_name": "hand", "occluded": False},
              {"x_trans": -50.5, "y_trans": 0.0, "z_trans": 12.25, "marker_name": "b", "subject_name": "S",
               "segment_name": "hand", "occluded": k == 1}]
        return t, {"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "world"},
                   "frame_number": 40 + k, "markers": mk}

    p = ros_file(tmp_path / "vr.mcap", VICON_RECEIVER_MARKERS, VICON_RECEIVER_MARKERS_MSGDEF, [msg(k) for k in range(3)],
                 topic="/vicon/S/markers")
    s = read_mcap(p)
    assert s.labels == ("a", "b") and s.meta["units"] == "mm" and s.rate == 100.0 and s.first_frame == 40
    np.testing.assert_allclose(s.positions[2, 0], [0.102, 0.2, 0.3], atol=1e-12)      # metres
    np.testing.assert_allclose(s.positions[0, 1], [-0.0505, 0.0, 0.01225], atol=1e-12)
    assert s.visible.tolist() == [[True, True], [True, False], [True, True]]

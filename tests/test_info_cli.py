import json

import numpy as np
import pytest
from conftest import shared_data

from articap.capture.formats import write_markers
from articap.capture.stream import MarkerStream
from articap.capture.summary import format_summary, summarize
from articap.pipelines.cli import main


def _stream(rng):
    T, M = 240, 3
    pos = rng.normal(scale=0.1, size=(T, M, 3))
    pos[10:22, 0] = np.nan    # 12 frames
    pos[100:105, 0] = np.nan  # 5 frames
    pos[:3, 1] = np.nan       # leading
    pos[:, 2] = np.nan        # never seen
    return MarkerStream(pos, labels=["a", "b", "c"], rate=120.0, first_frame=7,
                        meta={"units": "mm", "writer": "test writer"})


def test_summarize_counts_visibility_and_gaps(rng):
    s = summarize(_stream(rng))
    assert s["rate"] == 120.0 and s["frames"] == 240 and s["first_frame"] == 7 and s["duration"] == 2.0
    assert s["labels"] == ["a", "b", "c"] and s["units"] == "mm" and s["writer"] == "test writer"
    assert s["visible_fraction"] == {"a": 223 / 240, "b": 237 / 240, "c": 0.0}
    assert s["n_gaps"] == {"a": 2, "b": 1, "c": 1}
    assert s["longest_gap"]["a"] == {"frames": 12, "seconds": 0.1, "start": 10}
    assert s["longest_gap"]["b"] == {"frames": 3, "seconds": 0.025, "start": 0}
    assert s["longest_gap"]["c"]["frames"] == 240
    assert s["visible"] == pytest.approx((223 + 237) / 720)


def test_summarize_an_empty_capture():
    s = summarize(MarkerStream(np.zeros((0, 2, 3)), labels=["a", "b"], rate=100.0))
    assert s["frames"] == 0 and s["visible_fraction"] == {"a": 0.0, "b": 0.0} and s["n_gaps"] == {"a": 0, "b": 0}
    assert "a" in format_summary(s)


@pytest.mark.parametrize("ext", [".c3d", ".mcap"])
def test_info_json_prints_one_object_with_the_numbers(tmp_path, rng, capsys, ext):
    path = write_markers(_stream(rng), tmp_path / f"cap{ext}")
    assert main(["info", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)  # exactly one JSON object, nothing else
    assert out["rate"] == pytest.approx(120.0) and out["frames"] == 240 and out["first_frame"] == 7
    assert out["labels"] == ["a", "b", "c"] and out["units"] is not None
    assert out["visible_fraction"]["a"] == pytest.approx(223 / 240) and out["visible_fraction"]["c"] == 0.0
    assert out["longest_gap"]["a"]["frames"] == 12 and out["n_gaps"]["b"] == 1


def test_info_table_lists_every_marker(tmp_path, rng, capsys):
    path = write_markers(_stream(rng), tmp_path / "cap.c3d")
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "120 Hz" in out and "240 (first frame 7" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines()[-3:]}
    assert rows["a"][1] == "92.9%" and rows["a"][2] == "2" and rows["a"][3:5] == ["12", "fr"]
    assert rows["c"][1] == "0.0%"


def test_info_on_the_real_vicon_file(capsys):
    path = shared_data("c3d", "Vicon.c3d")
    assert main(["info", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rate"] == 100.0 and out["frames"] == 580 and len(out["labels"]) == 51
    assert out["units"] == "mm" and "Vicon" in out["writer"]
    vf = np.array(list(out["visible_fraction"].values()))
    assert 0.98 < vf.mean() < 1.0 and out["first_frame"] == 1


@pytest.mark.parametrize("name, content, message", [
    ("missing.c3d", None, "no such file"),
    ("notes.txt", b"hello", "unsupported capture extension '.txt'"),
    ("broken.c3d", b"\x00\x01garbage" * 10, "broken.c3d"),
    ("broken.mcap", b"\x89MCAP0\r\nnot really", "broken.mcap"),
    ("take.c3d", "dir", "take.c3d: is a directory, not a capture file"),
    ("session", "dir", "session: is a directory, not a capture file"),
    ("png.c3d", b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 20, "png.c3d: not a C3D file"),
])
def test_bad_input_prints_one_line_and_exits_2(tmp_path, capsys, name, content, message):
    path = tmp_path / name
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    assert main(["info", str(path)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert captured.out == "" and len(err) == 1 and err[0].startswith("articap info: error: ")
    assert message in err[0]


def test_info_json_carries_the_readers_warnings(tmp_path, rng, capsys):
    path = write_markers(_stream(rng), tmp_path / "cap.c3d")
    raw = path.read_bytes()
    (tmp_path / "cut.c3d").write_bytes(raw[: len(raw) - 3000])      # a take cut short: the reader warns
    assert main(["info", str(tmp_path / "cut.c3d"), "--json"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert any("frames the header claims" in w for w in out["warnings"])
    assert "frames the header claims" in captured.err                 # and still on stderr
    assert main(["info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == [f"{path}: 1 marker(s) never seen: ['c']"]


def test_info_table_escapes_control_characters_in_labels(rng):
    from articap.capture.stream import MarkerStream
    from articap.capture.summary import format_summary, summarize

    s = MarkerStream(rng.normal(size=(5, 2, 3)), labels=["ok", "bad\x1b[2J"], rate=100.0)
    text = format_summary(summarize(s))
    assert "\x1b" not in text and "'bad\\x1b[2J'" in text


def _arctic_npy(path, rng):
    pts = rng.normal(scale=300.0, size=(20, 2, 3))   # mm, as ARCTIC's release
    np.save(path, {"object": {"labels": ["top", "bottom"], "points": pts}}, allow_pickle=True)
    return path


def test_info_gives_units_and_a_str_writer_for_every_format(tmp_path, rng, capsys):
    s = MarkerStream(_stream(rng).positions, labels=["a", "b", "c"], rate=120.0)   # from memory: no meta
    files = [write_markers(s, tmp_path / "cap.c3d"), write_markers(s, tmp_path / "cap.mcap"),
             write_markers(s, tmp_path / "ros.mcap", schema="mocap4r2"), _arctic_npy(tmp_path / "take.npy", rng)]
    assert main(["info", *map(str, files), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)   # several files: one JSON list, in their order
    assert [o["source"] for o in out] == [str(f) for f in files]
    assert [o["units"] for o in out] == ["mm", "m", "m", "mm"]
    assert [o["writer"] for o in out] == ["articap", "articap", "articap", ""]
    assert [o["first_frame"] for o in out] == [1, 1, 1, 0]  # in-memory streams are written from frame 1


def test_info_of_several_files_prints_one_table_each(tmp_path, rng, capsys):
    a = write_markers(_stream(rng), tmp_path / "a.c3d")
    b = _arctic_npy(tmp_path / "b.npy", rng)
    assert main(["info", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    tables = out.split("\n\nfile")
    assert len(tables) == 2 and tables[0].startswith(f"file        {a}") and tables[1].startswith(f"        {b}")
    assert "units       mm (read as metres)" in tables[1] and "writer      unknown" in tables[1]


def test_info_of_several_files_stops_at_a_bad_one_with_one_line(tmp_path, rng, capsys):
    good = write_markers(_stream(rng), tmp_path / "good.c3d")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(good.read_bytes())           # a C3D renamed .mcap
    assert main(["info", str(good), str(bad), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    (line,) = captured.err.strip().splitlines()
    assert line == f"articap info: error: {bad}: not an MCAP file (it starts like a C3D file)"

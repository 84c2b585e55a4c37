import json
import subprocess
import sys
from pathlib import Path

import pytest

from articap.pipelines.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
VERBS = ["calibrate", "demo", "hands", "info", "object", "synth"]


def test_every_verb_has_a_one_line_help_and_upper_case_placeholders(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(VERBS) <= set(sub.choices)
    for verb in VERBS:
        with pytest.raises(SystemExit) as e:
            main([verb, "--help"])
        assert e.value.code == 0
        text = capsys.readouterr().out
        usage = text.split("\n\n")[0]
        assert usage.startswith(f"usage: articap {verb}")
        # positional placeholders are written like FILE / DIR / OBJECT_DIR, as the help texts refer to them
        assert not any(w in usage.split() for w in ("dir", "object_dir", "capture", "file")), usage


def test_top_level_help_lists_the_verbs_and_the_exit_status(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert all(v in out for v in VERBS) and "status 2" in out


def test_a_path_error_from_any_verb_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    r = subprocess.run([sys.executable, "-m", "articap.pipelines.cli", "demo", str(tmp_path / "notes.txt" / "d")],
                       capture_output=True, text=True, cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "notes.txt is a file, not a folder" in r.stderr


def test_info_json_is_exactly_one_strict_json_object(tmp_path, capsys):
    import numpy as np

    from articap.capture.formats import write_markers
    from articap.capture.stream import MarkerStream

    pos = np.full((5, 2, 3), np.nan)          # one marker never seen: no NaN may leak into the JSON
    pos[:, 0] = 0.1
    write_markers(MarkerStream(pos, labels=["a", "b"], rate=100.0), tmp_path / "t.mcap")
    assert main(["info", "--json", str(tmp_path / "t.mcap")]) == 0
    out = capsys.readouterr().out

    def reject(c):
        raise ValueError(f"non-standard JSON constant {c}")
    obj, end = json.JSONDecoder(parse_constant=reject).raw_decode(out)
    assert isinstance(obj, dict) and out[end:].strip() == ""
    assert obj["frames"] == 5 and obj["visible_fraction"]["b"] == 0.0


def test_version_and_empty_out(capsys):
    import pytest

    from articap import __version__
    from articap.pipelines.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"articap {__version__}"
    for verb in (["object", "o", "c.c3d"], ["hands", "s", "c.c3d"]):
        with pytest.raises(SystemExit) as e:
            main([*verb, "--out", " "])
        assert e.value.code == 2 and "--out: expected a folder, got an empty name" in capsys.readouterr().err


def test_real_data_folder_from_the_environment(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = "import conftest; print(conftest.SHARED_DATA)"
    env = {**os.environ, "ARTICAP_DATA": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parent, env=env, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert out == str(tmp_path)

import json
import subprocess
import sys
from pathlib import Path

import pytest

from articap.pipelines.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
VERBS = ["calibrate", "demo", "hands", "info", "new-object", "object", "synth"]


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


def _send_sigint():
    import os
    import signal
    import time

    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.2)                        # the Python handler runs here, or at the next bytecode


def test_ctrl_c_swallowed_by_a_library_during_imports_still_ends_the_run(tmp_path, monkeypatch, capsys):
    """trimesh wraps its optional imports in `except BaseException`: the run must stop at the next import."""
    from articap.pipelines.cli import object as object_cmd

    (tmp_path / "fresh_module_for_the_test.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))

    def run(args):
        try:
            _send_sigint()
        except BaseException:  # noqa: BLE001  (what trimesh does around its imports)
            pass
        import fresh_module_for_the_test  # noqa: F401
        (tmp_path / "written").write_text("the run went on")
        return 0

    monkeypatch.setattr(object_cmd, "run", run)
    assert main(["object", "o", "c.c3d", "--out", str(tmp_path / "o")]) == 130
    assert capsys.readouterr().err == "articap: interrupted\n"
    assert not (tmp_path / "written").exists()


def test_ctrl_c_inside_casadi_during_calibrate_is_status_130_and_writes_nothing(tmp_path, monkeypatch, capsys):
    from conftest import object_dataset

    from articap.calib import refine

    object_dataset(tmp_path, seed=0, seconds=2.0, calib_seconds=3.0, objects=["box"])
    real = refine._residual_function()
    calls = []

    def interrupting(*args):              # the signal arrives while casadi evaluates
        calls.append(1)
        if len(calls) == 3:
            import os
            import signal
            os.kill(os.getpid(), signal.SIGINT)
        return real(*args)

    monkeypatch.setattr(refine, "_residual_function", lambda: interrupting)
    obj = tmp_path / "objects" / "box"
    (obj / "calib.json").unlink(missing_ok=True)
    code = main(["calibrate", str(obj), str(tmp_path / "captures" / "sim" / "box_calib.c3d")])
    err = capsys.readouterr().err
    assert code == 130 and err == "articap: interrupted\n" and len(calls) >= 3
    assert not (obj / "calib.json").exists()


def test_ctrl_c_early_in_object_ends_with_status_130(tmp_path):
    """A real process interrupted 0.3 s in, while it imports: 130 and one line, no traceback, no output."""
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "articap.pipelines.cli", "object", str(tmp_path), "x.c3d",
                             "--out", str(tmp_path / "o")], stderr=subprocess.PIPE, text=True)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode in (130, -signal.SIGINT), err        # -2: still starting Python, before articap runs
    assert "Traceback" not in err or proc.returncode == -signal.SIGINT
    assert not (tmp_path / "o").exists()

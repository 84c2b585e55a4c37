"""`articap batch`: every sequence in parallel (process pool, Dask LocalCluster), failures contained, reruns skip."""
import html
import shutil

import numpy as np
import pytest

from articap.pipelines.cli import main
from articap.pipelines.runner.batch import format_table, run_batch, summary_line


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """Two objects, one take each of 0.5 s (one of them will be corrupted), nothing solved yet."""
    from articap.pipelines.demo.dataset import write_dataset

    folder = tmp_path_factory.mktemp("batch") / "ds"
    write_dataset(folder, seed=6, seconds=0.5, calib_seconds=4.0, rom_seconds=3.0, objects=("box", "laptop"),
                  truth_contact=False)
    return folder


def _corrupt(path):
    data = path.read_bytes()
    path.write_bytes(b"\0" * 512 + data[512:])   # the header block zeroed


def test_a_corrupt_capture_fails_its_sequence_and_the_others_finish_then_a_rerun_skips_them(ds):
    _corrupt(ds / "captures" / "s01" / "laptop_use_01.c3d")
    lines = []
    result = run_batch(ds, workers=2, echo=lines.append)
    rows = {r["sequence"]: r for r in result["rows"]}
    assert rows["s01/box_use_01"]["status"] == "done"
    bad = rows["s01/laptop_use_01"]
    assert bad["status"] == "failed" and "laptop_use_01.c3d" in bad["reason"] and "\n" not in bad["reason"]
    assert any("object box: done" in s for s in lines) and any("subject s01: done" in s for s in lines)
    table = format_table(result["rows"])
    assert "failed" in table and "laptop_use_01.c3d" in table
    assert summary_line(result["rows"]) == "2 sequences: 1 done, 0 up to date, 1 failed"
    again = {r["sequence"]: r["status"] for r in run_batch(ds, workers=1, echo=lines.append)["rows"]}
    assert again == {"s01/box_use_01": "up to date", "s01/laptop_use_01": "failed"}


def test_an_object_that_cannot_be_calibrated_fails_only_its_sequences(ds):
    _corrupt(ds / "captures" / "s01" / "laptop_calib.c3d")
    rows = {r["sequence"]: r for r in run_batch(ds, workers=1, echo=lambda s: None)["rows"]}
    assert rows["s01/box_use_01"]["status"] == "done"
    assert rows["s01/laptop_use_01"]["status"] == "failed"
    assert rows["s01/laptop_use_01"]["reason"].startswith("object laptop: ")


def test_dask_local_cluster_gives_the_results_of_the_process_pool(ds, tmp_path):
    pytest.importorskip("dask.distributed")
    other = tmp_path / "other"
    shutil.copytree(ds, other)
    a = run_batch(ds, "s01/box_*", workers=1, echo=lambda s: None)["rows"]
    b = run_batch(other, "s01/box_*", executor="dask", workers=2, echo=lambda s: None)["rows"]
    assert [r["status"] for r in a] == [r["status"] for r in b] == ["done"]
    with np.load(ds / "out/s01/box_use_01/hands.npz") as x, np.load(other / "out/s01/box_use_01/hands.npz") as y:
        for k in set(x.files) - {"source"}:   # the capture's path: the one thing a copied dataset changes
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def test_batch_options_are_checked(ds, capsys):
    assert main(["batch", str(ds), "--workers", "0"]) == 2
    assert "--workers must be >= 1" in capsys.readouterr().err
    assert main(["batch", str(ds), "--scheduler", "tcp://x:1"]) == 2
    assert "--scheduler is for --executor dask" in capsys.readouterr().err
    assert main(["batch", str(ds), "s09/*"]) == 2
    assert "no sequence matches" in capsys.readouterr().err
    assert main(["batch", str(ds), "--set", "nope=1"]) == 2
    assert "KEY one of" in capsys.readouterr().err


def test_one_bad_entry_fails_only_its_row_and_a_run_of_another_sequence_warns(ds, capsys):
    """A missing capture beside a good one and an unknown object in another entry: the box runs."""
    (ds / "captures" / "s01" / "laptop_use_01.c3d").unlink()
    toml = ds / "articap.toml"
    toml.write_text(toml.read_text() + '\n[[sequences]]\nsubject = "s01"\nname = "mixer_use_01"\nobject = "mixer"\n'
                                        'capture = "captures/s01/box_use_01.c3d"\n')
    missing = (f"{toml}: sequence s01/laptop_use_01: capture {ds / 'captures/s01/laptop_use_01.c3d'} "
               "does not exist")
    unknown = (f"{toml}: sequence s01/mixer_use_01: object 'mixer' is neither an [objects] table nor a folder "
               "objects/mixer with object.json")
    assert main(["batch", str(ds), "--workers", "1"]) == 1
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines() if line.startswith("s01/")}
    assert " done " in rows["s01/box_use_01"]
    assert rows["s01/laptop_use_01"].endswith(missing) and " failed " in rows["s01/laptop_use_01"]
    assert rows["s01/mixer_use_01"].endswith(unknown) and " failed " in rows["s01/mixer_use_01"]
    assert "object laptop" not in out   # nothing runs needs it: not calibrated
    index = (ds / "out" / "index.html").read_text()
    assert html.escape(missing) in index and html.escape(unknown) in index
    # the glob that leaves them out and the pipeline of the box: each other entry's problem is one warning
    for argv in (["batch", str(ds), "s01/box*", "--workers", "1"], ["pipeline", str(ds), "s01/box_use_01"]):
        assert main(argv) == 0
        err = capsys.readouterr().err
        assert err.splitlines() == [f"warning: {missing}", f"warning: {unknown}"], err
    # the pipeline of exactly that sequence fails on its line
    for key, line in (("s01/laptop_use_01", missing), ("s01/mixer_use_01", unknown)):
        assert main(["pipeline", str(ds), key]) == 2
        assert capsys.readouterr().err == f"articap pipeline: error: {line}\n"


def _read_only(monkeypatch, folder):
    """Writing under folder fails as on a read-only mount (EROFS; chmod does not stop root)."""
    import builtins
    import errno
    import io
    import os
    import tempfile
    from pathlib import Path

    folder = folder.resolve()
    real = {"mkdir": Path.mkdir, "open": builtins.open, "mkstemp": tempfile.mkstemp, "os_open": os.open}

    def inside(p) -> bool:
        return isinstance(p, (str, os.PathLike)) and Path(os.path.abspath(p)).is_relative_to(folder)

    def refuse(p):
        raise OSError(errno.EROFS, "Read-only file system", str(p))

    def mkdir(self, *a, **k):
        if inside(self) and not self.is_dir():
            refuse(self)
        return real["mkdir"](self, *a, **k)

    def open_(f, mode="r", *a, **k):
        if inside(f) and any(c in mode for c in "wax+"):
            refuse(f)
        return real["open"](f, mode, *a, **k)

    def mkstemp(*a, dir=None, **k):
        if dir is not None and inside(dir):
            refuse(os.path.join(dir, "x.part"))
        return real["mkstemp"](*a, dir=dir, **k)

    def os_open(p, flags, *a, **k):
        if inside(p) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            refuse(p)
        return real["os_open"](p, flags, *a, **k)

    monkeypatch.setattr(Path, "mkdir", mkdir)
    monkeypatch.setattr(builtins, "open", open_)
    monkeypatch.setattr(io, "open", open_)
    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    monkeypatch.setattr(os, "open", os_open)


def test_a_read_only_output_folder_is_one_line_naming_it_before_any_work(ds, capsys, monkeypatch):
    (ds / "out").mkdir()
    _read_only(monkeypatch, ds / "out")
    assert main(["batch", str(ds), "s01/box_use_01"]) == 2
    cap = capsys.readouterr()
    assert cap.err == f"articap batch: error: {ds / 'out'}: cannot write there (Read-only file system)\n"
    assert "object box" not in cap.out   # nothing calibrated or fitted first
    assert not (ds / "objects" / "box" / "calib.json").exists()


@pytest.fixture(scope="module")
def prepared(source, tmp_path_factory):
    """The source dataset with its objects calibrated and stage I fitted: a batch goes straight to its workers."""
    from articap.pipelines.runner.batch import prepare
    from articap.pipelines.runner.dataset import load_dataset

    folder = tmp_path_factory.mktemp("prepared") / "ds"
    shutil.copytree(source, folder)
    dataset = load_dataset(folder)
    rows, blocked = prepare(dataset, dataset.select(None), echo=lambda s: None)
    assert not blocked and all(r["status"] == "done" for r in rows), rows
    return folder


def _pool_workers(pid: int) -> list[int]:
    """The process pool's workers of process pid (spawned children running multiprocessing's spawn_main)."""
    from pathlib import Path

    found = []
    for d in Path("/proc").iterdir():
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if ppid == pid and b"spawn_main" in (d / "cmdline").read_bytes():
                found.append(int(d.name))
        except (OSError, ValueError, IndexError):
            continue
    return found


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="reads /proc for the worker processes")
@pytest.mark.parametrize("when", ["spawned", "importing", "in a stage"])   # 0 s, 0.5 s (numba, llvmlite), hands
def test_ctrl_c_in_a_batch_prints_one_line_exits_130_and_leaves_no_worker(prepared, tmp_path, when):
    """Ctrl-C at a terminal signals the whole process group: the pool's workers ignore it (no KeyboardInterrupt
    traceback from each), the parent says 'articap: interrupted', stops its workers and exits 130."""
    import os
    import signal
    import subprocess
    import sys
    import time

    ds = tmp_path / "ds"
    shutil.copytree(prepared, ds)
    proc = subprocess.Popen([sys.executable, "-m", "articap.pipelines.cli", "batch", str(ds), "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "ARTICAP_THREADS": "1"})
    try:
        deadline = time.monotonic() + 120
        while len(_pool_workers(proc.pid)) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        workers = _pool_workers(proc.pid)
        assert len(workers) == 2, proc.poll()
        if when == "importing":
            time.sleep(0.5)
        elif when == "in a stage":   # a sequence's object stage logged: its hands stage (seconds) is running
            logs = ds / "out" / "s01"
            while proc.poll() is None and time.monotonic() < deadline and not any(
                    "object: ran" in p.read_text() for p in logs.glob("*/log.txt")):
                time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)     # what the terminal does on Ctrl-C
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert err.endswith("articap: interrupted\n") and "Traceback" not in err and "KeyboardInterrupt" not in err, err
    deadline = time.monotonic() + 10
    while any(os.path.exists(f"/proc/{w}") and "Z" != open(f"/proc/{w}/stat").read().rsplit(")", 1)[1].split()[0]
              for w in workers if os.path.exists(f"/proc/{w}")) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [w for w in workers if os.path.exists(f"/proc/{w}")], "workers left running"

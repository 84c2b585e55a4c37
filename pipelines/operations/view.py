"""The view verb: a solved sequence as a Rerun recording (articap.pipelines.outputs.recording), written where
asked (default: <sequence>.rrd in the folder) and, on request, opened in the Rerun viewer when one is
installed and there is a display to open it on. `articap view` and the runner's export stage
(`--set export_rrd=true`) both call `record`."""
from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

from articap.pipelines.outputs.recording import import_rerun, write_recording

RRD_SUFFIX = ".rrd"


def recording_path(seq) -> Path:
    """Where a sequence's recording goes by default: <folder>/<sequence name>.rrd."""
    return Path(seq.folder) / f"{seq.name}{RRD_SUFFIX}"


def record(seq_dir, out=None, *, mesh_rate: float | None = None) -> dict:
    """Write the recording of a solved-sequence folder (or an opened Sequence) to `out` (default
    recording_path; mesh_rate: the hands posed at that many Hz, else every frame) -> write_recording's stats
    plus "bytes". The extra missing, a folder that is no
    solved sequence, a missing or damaged file: one-line ArticapErrors naming it."""
    from articap.pipelines.files.sequence_folder import opened

    import_rerun()   # before any work: the one line naming the extra
    seq = opened(seq_dir)
    path = recording_path(seq) if out is None else Path(out)
    stats = write_recording(seq, path, mesh_rate=mesh_rate)
    stats["bytes"] = path.stat().st_size
    return stats


def viewer_executable() -> str | None:
    """The Rerun viewer installed beside this Python (rerun-sdk ships it) or on PATH, else None."""
    here = Path(sys.executable).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    return str(here) if here.is_file() else shutil.which("rerun")


def open_viewer(path) -> str | None:
    """Open `path` in the Rerun viewer as a process of its own -> None when it was started, else why not."""
    import subprocess

    exe = viewer_executable()
    if exe is None:
        return "no Rerun viewer is installed here"
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display to open the viewer on (DISPLAY and WAYLAND_DISPLAY are unset)"
    subprocess.Popen([exe, str(path)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL, start_new_session=True)
    return None

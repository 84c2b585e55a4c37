"""contact.npz (articap.pipelines.files.contact_file) and its two heatmaps written from a contact run
(articap.pipelines.operations.contact.ContactRun) as its windows come: all three atomically and together,
one window of frames in memory at a time."""
from __future__ import annotations

from pathlib import Path

from articap.capture.formats.atomic import atomic_paths
from articap.pipelines.files.contact_file import ContactWriter
from articap.pipelines.outputs.heatmaps import write_heatmap


def write_contact_outputs(folder, run) -> list[Path]:
    """Write run.names (contact.npz, contact_hands.png, contact_object.png, or their --frames names) into
    folder -> their paths. run : a ContactRun, whose windows are read here (labelled as they are)."""
    paths = [Path(folder) / name for name in run.names]
    with atomic_paths(*paths) as (tmp_npz, *tmp_pngs):
        with ContactWriter(tmp_npz, run.frames, run.scalars, chunk_frames=run.window) as writer:
            for arrays in run.windows():
                writer.add(arrays)
        for tmp, (title, meshes) in zip(tmp_pngs, run.heatmaps()):
            write_heatmap(tmp, meshes, title)
    return paths

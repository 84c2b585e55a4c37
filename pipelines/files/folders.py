"""The one check of an output folder: that a run can write there, said in one line naming it."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from articap.errors import ArticapError


def writable_folder(folder, *, create: bool = True) -> Path:
    """One line naming `folder` when it cannot be written: a read-only mount, no permission, or a file in the way
    (the folder itself, or a folder on the way to it, is a file). A probe file is written and removed.

    create : make the folder (the dataset runner, which owns a sequence's folder and DATASET/out); False: only
        check that it could be made and written, probing the nearest folder on its way that exists (a per-file
        verb, which writes nothing before its checks pass and its work is done)."""
    from articap.capture.formats.atomic import path_problem

    folder = Path(folder)
    where = folder
    try:
        if create:
            folder.mkdir(parents=True, exist_ok=True)
        else:
            while not where.exists() and where != where.parent:
                where = where.parent
        fd, probe = tempfile.mkstemp(prefix=".write-check.", suffix=".part", dir=where)
    except OSError as e:
        in_the_way = isinstance(e, (FileExistsError, NotADirectoryError))
        reason = path_problem(e) if in_the_way else e.strerror or str(e)
        raise ArticapError(f"{folder}: cannot write there ({reason})") from None
    os.close(fd)
    os.remove(probe)
    return folder

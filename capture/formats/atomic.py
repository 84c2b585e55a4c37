"""Atomic file writes: write to a temporary name in the target's folder, then rename into place."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from articap.errors import ArticapError

#: what a temporary of atomic_path looks like (".<name>.<random>.part"): a killed run may leave one behind
TEMPORARY_GLOB = ".*.part"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside `path`; on success it replaces `path`, on error it is removed.

    An interrupted write therefore never leaves a half file under the final name.
    """
    path = Path(path)
    if path.is_dir():
        raise ArticapError(f"{path}: is a directory; cannot write a file there")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    except OSError as e:  # a user's output folder that is a file, read-only, on a full disk...
        raise _write_error(path, e) from None
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a written file gets the usual permissions
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        if isinstance(e, OSError):
            raise _write_error(path, e) from None
        raise


@contextlib.contextmanager
def atomic_paths(*paths: str | os.PathLike):
    """Like atomic_path for files that belong together (a result and its export): yields one temporary
    path per target; only when every one was written are they all moved into place, so a failed run
    never leaves one new file beside an old or missing partner."""
    with contextlib.ExitStack() as stack:
        tmps = [stack.enter_context(atomic_path(p)) for p in paths]
        yield tmps
    # ExitStack unwinds in reverse order; each atomic_path renames its own file on success


def _write_error(path: Path, e: OSError) -> ArticapError:
    """One line naming the target and what is wrong on the way to it."""
    return ArticapError(f"{path}: cannot write ({path_problem(e)})")


def path_problem(e: OSError) -> str:
    """What an OSError about a path means for the user: "out.txt is a file, not a folder" rather than
    "File exists" when a folder on the way is a file; else the system's reason and the path at fault."""
    name = Path(e.filename) if e.filename else None
    if isinstance(e, (NotADirectoryError, FileExistsError)) and name is not None:
        for p in (name, *name.parents):
            if p.exists() and not p.is_dir():
                return f"{p} is a file, not a folder"
    reason = e.strerror or str(e)
    return f"{name}: {reason}" if name is not None and not name.name.endswith(".part") else reason


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)

"""What a file is from its first bytes, so that a reader names a renamed file for what it is."""
from __future__ import annotations

C3D = "a C3D file"
HEAD_BYTES = 255 * 512 + 4  # a C3D header points at most 255 blocks ahead to its parameter section

_MAGIC = ((b"\x89PNG", "a PNG image"), (b"\x89MCAP", "an MCAP file"), (b"\x93NUMPY", "a NumPy .npy file"),
          (b"PK\x03\x04", "a zip archive (.npz?)"), (b"\x1f\x8b", "a gzip file"), (b"%PDF", "a PDF document"),
          (b"\xff\xd8\xff", "a JPEG image"))
_C3D_PROCESSORS = (84, 85, 86)  # INTEL, DEC, MIPS


def file_kind(head: bytes) -> str | None:
    """'an MCAP file', `C3D`, 'a PNG image', ... from the first `HEAD_BYTES` (or all) of a file; None if unknown."""
    kind = next((kind for magic, kind in _MAGIC if head.startswith(magic)), None)
    return kind or (C3D if _looks_like_c3d(head) else None)


def _looks_like_c3d(head: bytes) -> bool:
    # byte 2 of the header is 0x50 and the parameter section it points to names a processor type
    if len(head) < 512 or head[1] != 0x50 or head[0] < 2:
        return False
    at = (head[0] - 1) * 512 + 3
    return at < len(head) and head[at] in _C3D_PROCESSORS

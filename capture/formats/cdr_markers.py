"""Fast CDR (XCDR1) codec for mocap4r2_msgs/msg/Markers, the exact bytes of mcap_ros2: encodes
little-endian, decodes either byte order.

mcap_ros2's generic codec builds a Python object per field (~6 us per marker); this one walks the
fixed layout with struct and gathers the float64 triples with numpy. tests/test_mcap.py checks it
byte for byte against mcap_ros2 (the slow, obvious reference), whose DecoderFactory decodes a file
whose schema text differs from the layout below (articap.capture.formats.mcap.MarkerDecoderFactory
registers this one for the layout).

Layout (offsets after the 4-byte encapsulation header; CDR aligns each primitive to its size)::

    int32 sec, uint32 nanosec, uint32 len + frame_id bytes + NUL,   # std_msgs/Header
    align 4, uint32 frame_number, uint32 n,                          # sequence length
    n x [int8 id_type, align 4, int32 marker_index, uint32 len + name + NUL, align 8, float64 x, y, z]
"""
from __future__ import annotations

import re
import struct

import numpy as np

from .ros2_schemas import MOCAP4R2_MARKERS_MSGDEF

_ENCAP_LE = b"\x00\x01\x00\x00"
_II = struct.Struct("<iI")
_UU = struct.Struct("<II")
_U32 = struct.Struct("<I")
_PAD = (b"", b"\0", b"\0\0", b"\0\0\0", b"\0\0\0\0", b"\0" * 5, b"\0" * 6, b"\0" * 7)


def _normalise(msgdef: str) -> dict[str, tuple[str, ...]]:
    """Type name -> its field lines, comments and spacing removed (rosbag2 keeps the .msg comments)."""
    out, name = {}, "<top>"
    lines: list[str] = []
    for raw in msgdef.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line or re.fullmatch(r"={3,}", line):
            continue
        if line.startswith("MSG:"):
            out[name] = tuple(lines)
            name, lines = line[4:].strip().replace("/msg/", "/"), []
            continue
        lines.append(re.sub(r"\s*=\s*", "=", re.sub(r"\s+", " ", line)))
    out[name] = tuple(lines)
    return out


_REFERENCE = _normalise(MOCAP4R2_MARKERS_MSGDEF)


def layout_matches(msgdef: str) -> bool:
    """True when a file's schema text (str) defines exactly the mocap4r2 Markers layout coded here.

    No try: `_normalise` only splits and regex-substitutes a str; 6000 damaged and random texts
    raised nothing."""
    return _normalise(msgdef) == _REFERENCE


class MarkerPrefixes:
    """Per-marker CDR bytes before its float64 triple, for a marker starting 0 or 4 bytes past 8."""

    def __init__(self, labels, id_type: int):
        self.by_phase = []
        for phase in (0, 4):
            row = []
            for i, lab in enumerate(labels):
                name = lab.encode("utf-8") + b"\0"
                o = phase + 1
                p1 = (-o) % 4
                o += p1 + 8 + len(name)
                p2 = (-o) % 8
                row.append(struct.pack("<b", id_type) + _PAD[p1] + _II.pack(i, len(name)) + name + _PAD[p2])
            self.by_phase.append(row)


def encode(prefixes: MarkerPrefixes, sec: int, nanosec: int, frame_id: bytes, frame_number: int,
           idx: list[int], xyz: np.ndarray) -> bytes:
    """One Markers message: markers `idx` (columns) at positions xyz (k, 3) float64."""
    fid = frame_id + b"\0"
    parts = [_ENCAP_LE, _II.pack(sec, nanosec), _U32.pack(len(fid)), fid]
    o = 12 + len(fid)
    pad = (-o) % 4
    parts += [_PAD[pad], _UU.pack(frame_number, len(idx))]
    o += pad + 8
    if idx:
        raw = np.ascontiguousarray(xyz, dtype="<f8").tobytes()
        first = prefixes.by_phase[(o % 8) // 4][idx[0]]
        parts += [first, raw[:24]]
        row = prefixes.by_phase[0]  # every later marker starts 8-aligned (24-byte triples)
        for j in range(1, len(idx)):
            parts += [row[idx[j]], raw[24 * j:24 * j + 24]]
    return b"".join(parts)


# encapsulation kind (second byte of the 4-byte header) -> byte order: 0x00 CDR big-endian, 0x01 little-endian
_ORDER = {0: ">", 1: "<"}
_READ = {k: (struct.Struct(o + "iI").unpack_from, struct.Struct(o + "I").unpack_from,
             struct.Struct(o + "II").unpack_from, np.dtype(o + "f8")) for k, o in _ORDER.items()}


def decode(buf: bytes):
    """(sec, nanosec, frame_number, raw keys [(id_type, marker_index, name bytes)], xyz (k, 3) float64),
    from plain CDR in either byte order.

    Raises ValueError (or struct.error) on bytes that do not hold a whole message.
    """
    if len(buf) < 24 or buf[0] != 0 or buf[1] not in _READ:
        raise ValueError("not plain CDR (encapsulation 0x0000 or 0x0001)")
    ii, u32, uu, f8 = _READ[buf[1]]
    sec, nsec = ii(buf, 4)
    (L,) = u32(buf, 12)
    o = 16 + L
    o += (-(o - 4)) % 4
    frame_number, n = uu(buf, o)
    o += 8
    if n * 36 > len(buf):  # each marker takes at least 36 bytes: a corrupt count
        raise ValueError(f"{n} markers cannot fit in {len(buf)} bytes")
    keys, offs = [], []
    try:
        for _ in range(n):
            id_type = buf[o]
            o = (o + 4) & ~3  # past the int8, aligned to 4 (the 4-byte header keeps 4-alignment absolute)
            index, L = ii(buf, o)
            keys.append((id_type - 256 if id_type > 127 else id_type, index, buf[o + 8:o + 7 + L] if L > 1 else b""))
            o = ((o + 4 + L + 7) & ~7) + 4  # o + 8 + L, aligned to 8 relative to the header
            offs.append(o)
            o += 24
    except IndexError:  # buf[o] past the end: a corrupt name length before it (the contract says ValueError)
        raise ValueError(f"message of {len(buf)} bytes ends inside marker {len(keys)}") from None
    if o > len(buf):
        raise ValueError(f"message of {len(buf)} bytes ends inside marker data")
    offs = np.asarray(offs, np.intp)
    xyz = np.frombuffer(buf, np.uint8)[offs[:, None] + np.arange(24)].view(f8).reshape(n, 3)
    return sec, nsec, frame_number, keys, xyz.astype(np.float64, copy=False)

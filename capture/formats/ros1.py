"""A small ROS 1 message deserialiser driven by the ros1msg schema text stored in MCAP files.

ROS 1 bags converted to MCAP (``mcap convert``) keep ``vicon_bridge/Markers`` as ROS 1
serialisation: little-endian, no alignment, ``string`` and ``T[]`` prefixed by a uint32 count,
``time`` as uint32 secs + nsecs, ``Header`` meaning ``std_msgs/Header``. mcap-ros1-support would
pull in a ROS 1 toolchain for this one message family, so it is decoded here.

Decoded messages are SimpleNamespaces; ``time``/``duration`` fields come back with ``sec`` and
``nanosec`` like their ROS 2 counterparts, so one reader serves both.
"""
from __future__ import annotations

import re
import struct
from types import SimpleNamespace

_PRIMS = {
    "bool": "?", "int8": "b", "byte": "b", "uint8": "B", "char": "B", "int16": "h", "uint16": "H",
    "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float32": "f", "float64": "d",
}
_STRUCTS = {k: struct.Struct("<" + v) for k, v in _PRIMS.items()}
_U32 = struct.Struct("<I")
_FIELD = re.compile(r"^(\S+?)(\[(\d*)\])?\s+(\w+)$")


def parse_msgdef(name: str, text: str) -> dict[str, list[tuple[str, int | None, str]]]:
    """Type name -> fields [(type, array length: None scalar / -1 variable / n fixed, field name)]."""
    types, cur, fields = {}, name, []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if re.fullmatch(r"={3,}", line):
            types[cur], fields = fields, []
            cur = None
            continue
        if line.startswith("MSG:"):
            cur = line[4:].strip()
            continue
        if "=" in line.split()[-1] or re.match(r"^\S+\s+\w+\s*=", line):
            continue  # a constant
        m = _FIELD.match(line)
        if m is None or cur is None:
            raise ValueError(f"cannot parse ros1msg line {line!r}")
        typ, arr, n, fname = m.groups()
        fields.append((typ, None if arr is None else (int(n) if n else -1), fname))
    if cur is not None:
        types[cur] = fields
    return types


def _resolve(typ: str, pkg: str, types: dict) -> str:
    if typ == "Header":
        return "std_msgs/Header"
    if "/" in typ:
        return typ
    return f"{pkg}/{typ}" if f"{pkg}/{typ}" in types else typ


def _check_acyclic(name: str, types: dict) -> None:
    """A type that contains itself would recurse without end (RecursionError): ValueError instead."""
    path, done = [], set()

    def visit(typ: str) -> None:
        if typ in done or typ not in types:
            return
        if typ in path:
            raise ValueError(f"ros1msg type {typ} contains itself")
        path.append(typ)
        pkg = typ.split("/")[0]
        for ftype, _, _ in types[typ]:
            visit(_resolve(ftype, pkg, types))
        path.pop()
        done.add(typ)

    visit(name)


def make_decoder(name: str, text: str):
    """A function bytes -> SimpleNamespace for message type `name` (e.g. vicon_bridge/Markers)."""
    types = parse_msgdef(name, text)

    def read(typ: str, buf: bytes, o: int):
        st = _STRUCTS.get(typ)
        if st is not None:
            return st.unpack_from(buf, o)[0], o + st.size
        if typ == "string":
            (n,) = _U32.unpack_from(buf, o)
            o += 4
            if o + n > len(buf):
                raise ValueError("string runs past the message")
            return buf[o:o + n].decode("utf-8"), o + n
        if typ in ("time", "duration"):
            sec, nsec = struct.unpack_from("<II" if typ == "time" else "<ii", buf, o)
            return SimpleNamespace(sec=sec, nanosec=nsec), o + 8
        fields = types.get(typ)
        if fields is None:
            raise ValueError(f"ros1msg schema has no definition of {typ}")
        pkg = typ.split("/")[0]
        out = SimpleNamespace()
        for ftype, arr, fname in fields:
            ftype = _resolve(ftype, pkg, types)
            if arr is None:
                val, o = read(ftype, buf, o)
            else:
                if arr < 0:
                    (arr,) = _U32.unpack_from(buf, o)
                    o += 4
                    if arr > len(buf) - o:
                        raise ValueError(f"array of {arr} items cannot fit in the message")
                if ftype in ("uint8", "char"):
                    val, o = buf[o:o + arr], o + arr
                else:
                    val = []
                    for _ in range(arr):
                        v, o = read(ftype, buf, o)
                        val.append(v)
            setattr(out, fname, val)
        return out, o

    if name not in types:
        raise ValueError(f"ros1msg schema does not define {name}")
    _check_acyclic(name, types)

    def decode(buf: bytes):
        msg, o = read(name, buf, 0)
        if o > len(buf):
            raise ValueError("message shorter than its schema")
        return msg

    return decode

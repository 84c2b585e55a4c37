"""C3D header and parameter section: one neutral representation, two parsers, value decoders.

A C3D file is 512-byte blocks: a header block, a parameter section (groups and parameters), then
the data section. This module turns the first two into a `C3DHeader` and a dict
``"GROUP:NAME" -> Param`` holding the raw bytes, and decodes values per processor type
(INTEL little-endian IEEE, DEC little-endian words with DEC F-floats, SGI/MIPS big-endian IEEE).

Two ways to get there:

* `from_c3d_reader` uses the `c3d` package's `Reader` (the project's C3D dependency);
* `parse_lenient` is our own small parser, used only when `c3d.Reader` refuses a file that is
  still readable: it asserts that header and parameters agree (point count, scale, rate,
  analog counts), raises on a duplicate parameter name, and fails on unknown processor bytes.
  The lenient parser keeps the first of duplicate parameters, trusts the parameters over the
  header, and stops at the first record that does not fit, so a damaged tail costs only the
  parameters in it. We fall back to this parser rather than to `ezc3d` because ezc3d is a C++
  library that can take the whole process down on odd input (it segfaults on analog channels
  without ANALOG:SCALE / OFFSET, and throws on SGI/MIPS point data), needs a path on disk, and
  is only a test-time reference here. On every real test file both parsers give the same bytes.

Decoding values (ints, floats, strings) is ours for both paths, so the two agree by construction.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

PROCESSORS = {84: "intel", 85: "dec", 86: "mips"}


@dataclass(frozen=True)
class Param:
    """One parameter's raw record: bytes per element (-1 for chars), dimensions (Fortran order), data."""

    bpe: int
    dims: tuple[int, ...]
    data: bytes

    @property
    def n_elements(self) -> int:
        n = 1
        for d in self.dims:
            n *= d
        return n


@dataclass(frozen=True)
class C3DHeader:
    """The fields of the 512-byte header that matter for reading points."""

    parameter_block: int  # 1-based block index
    point_count: int
    analog_count: int  # analog words per 3D frame (channels x samples per frame)
    first_frame: int
    last_frame: int
    scale: float
    data_block: int  # 1-based block index
    analog_per_frame: int
    rate: float


# -- floats -----------------------------------------------------------------------------------

def dec_to_float32(raw: np.ndarray) -> np.ndarray:
    """DEC F-floats to IEEE float32.

    raw : (...) uint32, the 4 bytes of each value read little-endian.
    DEC stores the two 16-bit halves swapped relative to IEEE and biases the exponent by 2 more
    (a DEC float reads as 4x its value once the halves are swapped). Swapping the halves and
    dividing by 4 is exact except for DEC exponents 0 and 1 (zero / tiny values), the same
    approximation the `c3d` package makes by decrementing the exponent.
    """
    raw = np.asarray(raw, dtype=np.uint32)
    swapped = ((raw >> np.uint32(16)) | (raw << np.uint32(16))).astype(np.uint32)
    return swapped.view(np.float32) / np.float32(4.0)


def _dtype(proc: str, kind: str, size: int) -> np.dtype:
    order = ">" if proc == "mips" else "<"
    return np.dtype(f"{order}{kind}{size}")


def floats(raw: bytes, proc: str) -> np.ndarray:
    """Raw bytes -> (n,) float64 from 32-bit floats in the processor's format."""
    n = len(raw) // 4
    if proc == "dec":
        return dec_to_float32(np.frombuffer(raw, dtype="<u4", count=n)).astype(np.float64)
    return np.frombuffer(raw, dtype=_dtype(proc, "f", 4), count=n).astype(np.float64)


def header_float(raw: bytes, proc: str) -> float:
    return float(floats(raw, proc)[0])


# -- header -----------------------------------------------------------------------------------

def processor_of(buf: bytes, parameter_block: int) -> int | None:
    """The processor byte (84 INTEL, 85 DEC, 86 MIPS) of the parameter section, None if out of range."""
    at = (parameter_block - 1) * 512 + 3
    if parameter_block < 1 or at >= len(buf):
        return None
    return buf[at]


def parse_header(buf: bytes, proc: str) -> C3DHeader:
    """Our own read of the header block (used with the lenient parameter parser)."""
    order = ">" if proc == "mips" else "<"
    words = struct.unpack(order + "H" * 12, buf[:24])
    return C3DHeader(
        parameter_block=buf[0],
        point_count=words[1],
        analog_count=words[2],
        first_frame=words[3],
        last_frame=words[4],
        scale=header_float(buf[12:16], proc),
        data_block=words[8],
        analog_per_frame=words[9],
        rate=header_float(buf[20:24], proc),
    )


# -- parameter section ------------------------------------------------------------------------

def from_c3d_reader(reader) -> tuple[C3DHeader, dict[str, Param]]:
    """Header and parameters as parsed by a `c3d.Reader` (raw bytes kept, decoding is ours)."""
    h = reader.header
    header = C3DHeader(
        parameter_block=int(h.parameter_block),
        point_count=int(h.point_count),
        analog_count=int(h.analog_count),
        first_frame=int(h.first_frame),
        last_frame=int(h.last_frame),
        scale=float(h.scale_factor),
        data_block=int(h.data_block),
        analog_per_frame=int(h.analog_per_frame),
        rate=float(h.frame_rate),
    )
    params: dict[str, Param] = {}
    for gname, group in reader.group_items():  # names only (ints are the same groups)
        for pname, p in group.param_items():
            key = f"{gname.strip().upper()}:{pname.strip().upper()}"
            params.setdefault(key, Param(int(p.bytes_per_element), tuple(int(d) for d in p.dimensions),
                                         bytes(p.bytes or b"")))
    return header, params


def _decode_name(raw: bytes) -> str:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.strip().upper()


def parse_lenient(buf: bytes, parameter_block: int, proc: str) -> tuple[dict[str, Param], list[str]]:
    """Our own parameter-section parse: (params, notes about anything skipped).

    Records are: int8 name length (negative = locked), int8 group id (negative = a group,
    positive = a parameter of that group), the name, int16 offset to the next record (counted
    from the offset field itself, 0 = last record), then for a parameter: int8 bytes per element,
    uint8 number of dimensions, the dimensions, the data, uint8 description length, description.
    """
    order = ">" if proc == "mips" else "<"
    start = (parameter_block - 1) * 512
    n_blocks = buf[start + 2] if start + 2 < len(buf) else 0
    # the section's own length when it is plausible, otherwise whatever the file holds
    end = min(len(buf), start + 512 * n_blocks) if n_blocks else len(buf)
    notes: list[str] = []
    groups: dict[int, str] = {}
    raw_params: list[tuple[int, str, Param]] = []
    at = start + 4
    while at + 2 <= end:
        name_len, gid = struct.unpack_from("bb", buf, at)
        if name_len == 0 or gid == 0:
            break
        name_len = abs(name_len)
        name_end = at + 2 + name_len
        if name_end + 2 > end:
            notes.append("parameter section ends inside a record")
            break
        name = _decode_name(buf[at + 2:name_end])
        (offset,) = struct.unpack_from(order + "h", buf, name_end)
        body = name_end + 2
        nxt = body - 2 + offset if offset > 0 else end
        if gid < 0:
            groups.setdefault(-gid, name)
        else:
            p = _parse_param_body(buf, body, min(nxt, end) if offset > 0 else end)
            if p is None:
                notes.append(f"parameter {name} is cut short")
            else:
                raw_params.append((gid, name, p))
        if offset <= 0 or nxt <= at:
            break
        at = nxt
    params: dict[str, Param] = {}
    for gid, name, p in raw_params:
        gname = groups.get(gid)
        if gname is None:
            continue  # a parameter of an undefined group cannot be addressed
        key = f"{gname}:{name}"
        if key in params:
            notes.append(f"duplicate parameter {key} (kept the first)")
            continue
        params[key] = p
    return params, notes


def _parse_param_body(buf: bytes, at: int, end: int) -> Param | None:
    if at + 2 > end:
        return None
    bpe, ndims = struct.unpack_from("bB", buf, at)
    at += 2
    if at + ndims > end:
        return None
    dims = tuple(buf[at:at + ndims])
    at += ndims
    n = 1
    for d in dims:
        n *= d
    size = n * abs(bpe)
    if at + size > end:
        return None
    return Param(int(bpe), dims, bytes(buf[at:at + size]))


# -- value decoders ---------------------------------------------------------------------------

def ints(p: Param, proc: str, *, unsigned: bool = True) -> np.ndarray:
    """(n,) int64 of an integer parameter (1, 2 or 4 bytes per element); 16-bit read unsigned by default."""
    size = abs(p.bpe)
    if size not in (1, 2, 4) or not p.data:
        return np.zeros(0, dtype=np.int64)
    kind = "u" if unsigned else "i"
    n = len(p.data) // size
    return np.frombuffer(p.data, dtype=_dtype(proc, kind, size), count=n).astype(np.int64)


def float_values(p: Param, proc: str) -> np.ndarray:
    """(n,) float64 of a parameter: 4-byte elements as floats, 1/2-byte elements as signed ints."""
    if p.bpe == 4:
        return floats(p.data, proc)
    if p.bpe in (1, 2):
        return ints(p, proc, unsigned=False).astype(np.float64)
    return np.zeros(0)


def _decode_text(raw: bytes) -> str:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.replace("\x00", " ").strip()


def strings(p: Param) -> list[str]:
    """Strings of a character parameter (dims [length, count, ...]); stripped."""
    if p.bpe not in (-1, 1):
        return []
    if len(p.dims) <= 1:
        return [_decode_text(p.data)]
    width = p.dims[0]
    if width == 0:
        return []
    count = min(p.n_elements // width, -(-len(p.data) // width))  # never past the bytes held
    return [_decode_text(p.data[i * width:(i + 1) * width]) for i in range(count)]

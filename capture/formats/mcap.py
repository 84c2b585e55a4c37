"""MCAP marker files: read and write MarkerStreams as articap's own chunk schema or ROS 2 messages.

Reads
- ``articap/MarkerChunk`` (articap's own schema, `ARTICAP_SCHEMA_TEXT`): exact float64, fast, everything kept.
- ``mocap4r2_msgs/msg/Markers`` (ROS 2, CDR; metres) and its older name ``mocap_msgs/msg/Markers``.
- ``vicon_bridge/msg/Markers`` (ROS 2, CDR) and ``vicon_bridge/Markers`` (ROS 1 bags converted to
  MCAP; decoded by articap.capture.formats.ros1): millimetres, ``occluded`` markers are gaps; the unlabeled
  markers the bridges publish in the same message (no subject, no name) are anonymous points, linked frame to
  frame into ``*N`` trajectories after the named columns (as ``vicon_receiver``'s).
- ``vicon_receiver/msg/MarkerPositions`` (ROS 2 Vicon receivers, CDR): float32 millimetres, names as
  vicon_bridge's, ``occluded`` markers are gaps.
- ``sensor_msgs/msg/PointCloud2`` (ROS 2, CDR; metres): anonymous points with no identity, linked frame to
  frame into trajectories named ``*0``, ``*1``, ... (articap.capture.anonymous.link_points) for labelling.

Writes ``schema="articap"`` (default, fast, lossless) or ``schema="mocap4r2"`` (ROS tools open it;
only what a ROS message can hold: visible positions, float64, so exact; filled gaps and residuals
are not written and read back as gaps / no residual).

ROS messages -> frames. One message is one frame. Timestamps are ``header.stamp`` (or the MCAP
log time when any stamp is zero). The rate is the one articap recorded in the channel metadata,
else the ``rate`` argument, else estimated: 1 / median timestamp step, refined by the slope of
frame index against time over the whole file (so clock jitter averages out), snapped to a whole Hz
when within 0.1%. Row = round((t - t0) * rate), the grid placed through the middle of the jitter;
``meta["mcap_timestamp_jitter_frames"]`` is the largest distance of a stamp from its row and
``meta["mcap_frame_number_mismatches"]`` counts messages whose ``frame_number`` step disagrees with
their row (a rate or clock problem worth a look). A dropped message is an all-gap frame; a marker
missing from a message (or NaN, or occluded) is a gap there. Two messages on one row must be
identical (a repeated message), otherwise it is an error. ``first_frame`` is the ``frame_number`` of
the earliest message.

Marker labels. mocap4r2: ``marker_name`` (``id_type`` USE_NAME or USE_BOTH), else
``f"M{marker_index:03d}"``. vicon_bridge: ``marker_name`` when marker names are unique across all
subjects of the file, otherwise ``"subject:marker"`` for every marker (Vicon's own C3D convention).

articap's chunk schema: `ARTICAP_SCHEMA_TEXT` below is its specification (channel metadata,
message layout); every file written with schema="articap" carries it in its schema record.

Decoding: ROS messages go through mcap's ``DecoderFactory`` interface: `MarkerDecoderFactory`
(articap's fast CDR decoder for the two mocap4r2 Markers schema names, and the ROS 1 decoder) first,
then mcap-ros2-support's DecoderFactory for any other ROS 2 layout.

Reader-owned meta keys: ``source`` (the file read), ``mcap_topic``, ``mcap_schema``, ``units`` of the
file ("m"; "mm" for vicon_bridge), ``writer`` (the MCAP header's library, '' if none); every other
key of ``meta`` round-trips unchanged. A topic on which no marker is ever seen is read, with a warning.
"""
from __future__ import annotations

import contextlib
import functools
import io
import json
import math
import numbers
import os
import struct
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.decoder import DecoderFactory

from articap.capture.anonymous import anonymous_name, link_points
from articap.capture.stream import MarkerStream
from articap.errors import ArticapError, CaptureFormatError, MarkerDataError

from . import CaptureWarning
from . import cdr_markers as _cdr
from .atomic import atomic_path
from .ros2_schemas import (
    MOCAP4R2_MARKERS,
    MOCAP4R2_MARKERS_MSGDEF,
    ROS1_MARKER_SCHEMAS,
    ROS2_MARKER_SCHEMAS,
)
from .sniff import HEAD_BYTES, file_kind

ARTICAP_SCHEMA = "articap/MarkerChunk"
ARTICAP_ENCODING = "articap.chunk.v1"
# The specification of the schema, written into every articap-schema file's schema record (so a
# file documents itself) and the reference for readers in other languages.
ARTICAP_SCHEMA_TEXT = """\
articap/MarkerChunk, articap's chunk schema (version 1)

Channel ``message_encoding`` = schema encoding = ``articap.chunk.v1``. Channel metadata (all str): ``articap.version`` "1", ``articap.labels`` JSON list of str,
``articap.rate`` repr(float) (exact), ``articap.first_frame``, ``articap.n_frames``,
``articap.residual`` / ``articap.filled`` "0"|"1", ``articap.meta`` JSON (numpy values become lists,
other non-JSON values their str()). Each message holds rows [row0, row0 + n) of the stream,
little-endian::

    header   24 bytes: magic b"ACM1", u16 version=1, u16 flags (1 residual, 2 filled), i64 row0,
             u32 n, u32 M
    positions  f8[n, M, 3]   metres, NaN where absent
    residual   f8[n, M]      if flags & 1
    visible    packbits(bool[n, M]) (ceil(n*M/8) bytes, big-endian bit order as np.packbits)
    filled     packbits(bool[n, M])  if flags & 2

The messages must tile [0, n_frames) exactly. Files written with schema="mocap4r2" carry the same
channel metadata (plus ``articap.t0_ns``, the stamp of row 0) so that labels of never-seen markers,
the rate, first_frame and meta come back; ROS tools ignore it.
"""
_MAGIC = b"ACM1"
_HEAD = struct.Struct("<4sHHqII")  # 24 bytes, keeps the float64 block 8-aligned
_FLAG_RESIDUAL, _FLAG_FILLED = 1, 2
_CHUNK_FRAMES = 2048  # frames per articap message: ~1 MB at 20 markers
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_MAX_CHUNK_BYTES = 1 << 30  # refuse decompressing a chunk that claims more (corrupt header)

_USE_NAME, _USE_INDEX, _USE_BOTH = 0, 1, 2
_MM_FAMILIES = ("vicon_bridge", "vicon_receiver")   # Vicon's DataStream SDK millimetres
_READER_KEYS = ("source", "mcap_topic", "mcap_schema", "units", "writer")  # describe the file read, not the stream

# What the third-party parsers raise on damaged bytes, measured by feeding them truncated,
# byte-flipped, inserted-byte and random-byte files (articap, mocap4r2, vicon_bridge ROS 1 / ROS 2
# seeds; zstd and uncompressed chunks). Anything else raised inside these calls is a bug in articap.
# Message decoders on damaged message bytes (~24000 messages): mcap_ros2's generic CDR decoder
# raises struct.error, ValueError and UnicodeDecodeError (a ValueError); so do our cdr_markers and
# ros1 codecs (their contract).
_MESSAGE_ERRORS = (ValueError, struct.error)


@functools.cache
def _mcap_parse_errors() -> tuple:
    """mcap's StreamReader / breakup_chunk, measured on ~14000 damaged files: its McapError family
    (EndOfFile, InvalidMagic, RecordLengthLimitExceeded...), CRCValidationError (a ValueError),
    zstandard's ZstdError, lz4.frame's RuntimeError, struct.error, UnicodeDecodeError (record
    strings), MemoryError and OverflowError (a corrupt record length). Imported with the parser."""
    from mcap.exceptions import McapError
    from zstandard import ZstdError

    return (McapError, ZstdError, RuntimeError, ValueError, struct.error, MemoryError, OverflowError)


# What mcap-ros2-support's DecoderFactory raises on schema text it cannot use, measured on ~4000
# damaged texts: its msg parser's own classes (InvalidSpecification, InvalidValue; they live in its
# private mcap_ros2._vendor, so they are matched by package, never imported), McapROS2DecodeError
# (the text does not define the schema's name), and NameError, TypeError, NotImplementedError,
# IndexError, ValueError from inside its parser.
_ROS2_SCHEMA_ERRORS = (NameError, TypeError, NotImplementedError, IndexError, ValueError)


def _is_ros2_schema_error(exc: BaseException) -> bool:
    return isinstance(exc, _ROS2_SCHEMA_ERRORS) or type(exc).__module__.split(".")[0] == "mcap_ros2"


# --------------------------------------------------------------------------- helpers
def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj, key=str)
    return str(obj)


def _stream_metadata(stream: MarkerStream, extra: dict | None = None) -> dict[str, str]:
    meta = {k: v for k, v in stream.meta.items() if k not in _READER_KEYS}
    md = {
        "articap.version": "1",
        "articap.labels": json.dumps(list(stream.labels)),
        "articap.rate": repr(float(stream.rate)),
        "articap.first_frame": str(int(stream.first_frame)),
        "articap.n_frames": str(int(stream.n_frames)),
        "articap.residual": "1" if stream.residual is not None else "0",
        "articap.filled": "1" if stream.filled.any() else "0",
        "articap.meta": json.dumps(meta, default=_json_default, allow_nan=True),
    }
    md.update(extra or {})
    return md


def _check_writable(stream: MarkerStream, path: Path) -> None:
    if not isinstance(stream, MarkerStream):
        raise TypeError(f"{path}: write_mcap needs a MarkerStream, got {type(stream).__name__}")
    if stream.n_markers == 0:
        raise MarkerDataError(f"{path}: nothing to write: the stream has zero markers")
    if stream.n_frames == 0:
        raise MarkerDataError(f"{path}: nothing to write: the stream has zero frames")
    if path.suffix.lower() != ".mcap":
        raise CaptureFormatError(f"{path}: an MCAP file must end in .mcap, not {path.suffix or '(none)'!r}")


# --------------------------------------------------------------------------- writing
def write_mcap(stream: MarkerStream, path: str | os.PathLike, *, schema: str = "articap",
               topic: str = "/markers") -> None:
    """Write `stream` to an MCAP file atomically.

    schema : "articap" (lossless, fast) or "mocap4r2" (mocap4r2_msgs/msg/Markers, one CDR message per
             frame, visible markers only, metres).
    topic  : channel topic name.
    """
    from mcap.writer import CompressionType, Writer

    path = Path(path)
    _check_writable(stream, path)
    if schema not in ("articap", "mocap4r2"):
        raise CaptureFormatError(f"{path}: unknown MCAP schema {schema!r}; use 'articap' or 'mocap4r2'")
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        w = Writer(f, chunk_size=4 << 20, compression=CompressionType.ZSTD, enable_data_crcs=True)
        if schema == "articap":
            w.start(profile="", library="articap")
            _write_articap(w, stream, topic)
        else:
            w.start(profile="ros2", library="articap")
            _write_mocap4r2(w, stream, topic)
        w.finish()


def _write_articap(w, stream: MarkerStream, topic: str) -> None:
    sid = w.register_schema(ARTICAP_SCHEMA, ARTICAP_ENCODING, ARTICAP_SCHEMA_TEXT.encode())
    cid = w.register_channel(topic, ARTICAP_ENCODING, sid, _stream_metadata(stream))
    T, M = stream.n_frames, stream.n_markers
    flags = (_FLAG_RESIDUAL if stream.residual is not None else 0) | \
            (_FLAG_FILLED if stream.filled.any() else 0)
    pos = np.ascontiguousarray(stream.positions, dtype="<f8")
    res = None if stream.residual is None else np.ascontiguousarray(stream.residual, dtype="<f8")
    for r0 in range(0, T, _CHUNK_FRAMES):
        r1 = min(T, r0 + _CHUNK_FRAMES)
        parts = [_HEAD.pack(_MAGIC, 1, flags, r0, r1 - r0, M), pos[r0:r1].tobytes()]
        if res is not None:
            parts.append(res[r0:r1].tobytes())
        parts.append(np.packbits(stream.visible[r0:r1].ravel()).tobytes())
        if flags & _FLAG_FILLED:
            parts.append(np.packbits(stream.filled[r0:r1].ravel()).tobytes())
        t_ns = int(round(max(0.0, (stream.first_frame + r0) / stream.rate) * 1e9))
        w.add_message(cid, log_time=t_ns, data=b"".join(parts), publish_time=t_ns, sequence=r0)


def _write_mocap4r2(w, stream: MarkerStream, topic: str) -> None:
    T = stream.n_frames
    # stamps: the stream's own clock (frame / rate) when that is >= 0, row 0 at t0
    t0_ns = int(round(stream.first_frame / stream.rate * 1e9)) if stream.first_frame >= 0 else 0
    t_ns = t0_ns + np.rint(np.arange(T) * (1e9 / stream.rate)).astype(np.int64)
    sid = w.register_schema(MOCAP4R2_MARKERS, "ros2msg", MOCAP4R2_MARKERS_MSGDEF.encode())
    cid = w.register_channel(topic, "cdr", sid, _stream_metadata(stream, {"articap.t0_ns": str(t0_ns)}))
    frame0 = stream.first_frame if 0 <= stream.first_frame and stream.first_frame + T < 2**32 else 0
    prefixes = _cdr.MarkerPrefixes(stream.labels, _USE_BOTH)  # marker_index = column
    vis, pos = stream.visible, stream.positions
    for t in range(T):
        idx = np.flatnonzero(vis[t])
        tt = int(t_ns[t])
        data = _cdr.encode(prefixes, tt // 1_000_000_000, tt % 1_000_000_000, b"world", frame0 + t,
                           idx.tolist(), pos[t, idx])
        w.add_message(cid, log_time=tt, data=data, publish_time=tt, sequence=t)


# --------------------------------------------------------------------------- reading: container
def _readable(ch, schemas) -> bool:
    """A channel articap can read markers from."""
    s = schemas.get(ch.schema_id)
    name = s.name if s is not None else ""
    return ch.message_encoding == ARTICAP_ENCODING or (
        ch.message_encoding == "cdr" and name in ROS2_MARKER_SCHEMAS) or (
        ch.message_encoding == "ros1" and name in ROS1_MARKER_SCHEMAS)


def _scan(path: Path, f, size: int, topic: str | None):
    """Schemas, channels, the messages (by channel id) of marker channels (or of `topic`), CRCs
    checked, and the header's library (the writer). Messages of other channels (camera images...) are
    not kept."""
    from mcap.records import Channel, Chunk, DataEnd, Header, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    schemas, channels, messages, header = {}, {}, {}, {}

    def take(rec):
        if isinstance(rec, Header):
            header["library"] = rec.library
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
            if rec.topic == topic or _readable(rec, schemas):
                messages.setdefault(rec.id, [])
        elif isinstance(rec, Message):
            kept = messages.get(rec.channel_id)
            if kept is not None:
                kept.append(rec)

    reader = StreamReader(f, emit_chunks=True, validate_crcs=True, record_size_limit=size)
    in_data = True
    for rec in reader.records:
        if isinstance(rec, DataEnd):
            in_data = False  # the summary repeats schemas and channels outside the data CRC: skip them
        elif not in_data:
            # ...unless the data section never had them: a recording stopped before its first message
            # has its channels only here, and should say "no messages", not "no marker topic"
            if isinstance(rec, Schema) and rec.id not in schemas:
                schemas[rec.id] = rec
            elif isinstance(rec, Channel) and rec.id not in channels:
                take(rec)
            continue
        elif isinstance(rec, Chunk):
            if rec.compression not in ("", "zstd", "lz4"):
                raise CaptureFormatError(f"{path}: unsupported MCAP chunk compression {rec.compression!r}")
            if rec.uncompressed_size > _MAX_CHUNK_BYTES:
                raise CaptureFormatError(f"{path}: corrupt MCAP chunk (claims {rec.uncompressed_size} bytes)")
            for inner in breakup_chunk(rec, validate_crc=True):
                take(inner)
        else:
            take(rec)
    return schemas, channels, messages, header.get("library", "")


def _load(path: Path, topic: str | None):
    if path.suffix.lower() != ".mcap":
        raise CaptureFormatError(f"{path}: not an MCAP file name (extension {path.suffix or '(none)'!r}, "
                                 "expected .mcap)")
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise CaptureFormatError(f"{path}: no such file") from None
    except OSError as exc:
        raise CaptureFormatError(f"{path}: cannot read: {_one_line(exc)}") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        if size == 0:
            raise CaptureFormatError(f"{path}: empty file")
        if f.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            f.seek(0)
            kind = file_kind(f.read(HEAD_BYTES))  # a renamed file: say what it is
            why = f"it starts like {kind}" if kind else "bad magic bytes at the start"
            raise CaptureFormatError(f"{path}: not an MCAP file ({why})")
        f.seek(max(0, size - len(_MCAP_MAGIC)))
        if size < 2 * len(_MCAP_MAGIC) + 9 or f.read() != _MCAP_MAGIC:
            raise CaptureFormatError(f"{path}: truncated MCAP file ({size} bytes, no end magic): the "
                                     "recording was cut short; `mcap recover` can salvage its messages")
        f.seek(0)
        try:
            return _scan(path, f, size, topic)
        except _mcap_parse_errors() as exc:
            raise CaptureFormatError(f"{path}: corrupt MCAP file ({_one_line(exc)})") from None


def _pick_topic(path: Path, schemas, channels, messages, topic: str | None):
    """(topic, schema name, channel, sorted messages) of the marker topic to read."""
    by_topic: dict[str, list] = {}
    for ch in channels.values():
        by_topic.setdefault(ch.topic, []).append(ch)

    def schema_name(ch) -> str:
        s = schemas.get(ch.schema_id)
        return s.name if s is not None else "(no schema)"

    def readable(ch) -> bool:
        return _readable(ch, schemas)

    def listing(chs) -> str:
        return ", ".join(f"{c.topic} ({schema_name(c)})" for c in chs) or "none"

    all_channels = sorted(channels.values(), key=lambda c: c.topic)
    if topic is not None:
        chs = by_topic.get(topic)
        if not chs:
            raise CaptureFormatError(f"{path}: no topic {topic!r}; topics: {listing(all_channels)}")
    else:
        cands = {c.topic for c in all_channels if readable(c)}
        if len(cands) > 1:
            raise CaptureFormatError(f"{path}: several marker topics: "
                                     f"{listing([c for c in all_channels if c.topic in cands])}; "
                                     "choose one (--topic on the command line, topic= in Python)")
        if not cands:
            raise CaptureFormatError(f"{path}: no marker topic (articap/MarkerChunk, mocap4r2_msgs/msg/Markers "
                                     f"or vicon_bridge Markers); topics: {listing(all_channels)}")
        topic = cands.pop()
        chs = by_topic[topic]
    names = {schema_name(c) for c in chs}
    if len(names) > 1:
        raise CaptureFormatError(f"{path}: topic {topic!r} mixes schemas {sorted(names)}")
    name = names.pop()
    ch = chs[0]
    if not readable(ch):
        raise CaptureFormatError(f"{path}: topic {topic!r} holds {name} ({ch.message_encoding}); articap reads "
                                 "articap/MarkerChunk, mocap4r2_msgs/msg/Markers and vicon_bridge Markers "
                                 "(ROS 1 or 2)")
    msgs = [m for c in chs for m in messages.get(c.id, [])]
    if not msgs:
        raise MarkerDataError(f"{path}: topic {topic!r} has no messages: the recording holds zero frames")
    msgs.sort(key=lambda m: (m.log_time, m.sequence))
    return topic, name, ch, msgs


def read_mcap(path: str | os.PathLike, *, topic: str | None = None, rate: float | None = None) -> MarkerStream:
    """Read the marker topic of an MCAP file into a MarkerStream (metres, NaN where unseen).

    topic : which topic to read; needed only when the file has several marker topics.
    rate  : Hz used to turn ROS timestamps into frames when the file does not record one
            (a file that records its rate must agree with it).
    """
    path = Path(path)
    if rate is not None and not (isinstance(rate, numbers.Real) and math.isfinite(rate) and rate > 0):
        raise MarkerDataError(f"{path}: rate must be a positive number of Hz, got {rate!r}")
    schemas, channels, messages, library = _load(path, topic)
    topic, name, ch, msgs = _pick_topic(path, schemas, channels, messages, topic)
    header = _articap_header(path, ch.metadata, rate)
    if ch.message_encoding == ARTICAP_ENCODING:
        if header is None:
            raise CaptureFormatError(f"{path}: articap channel {topic!r} lacks its articap.* metadata")
        fields = _decode_articap(path, header, msgs)
    else:
        fields = _decode_ros(path, ch, schemas[ch.schema_id], msgs, header, rate)
    meta = dict(fields.pop("meta"))
    units = "mm" if ROS2_MARKER_SCHEMAS.get(name, ROS1_MARKER_SCHEMAS.get(name)) in _MM_FAMILIES else "m"
    meta.update(source=str(path), mcap_topic=topic, mcap_schema=name, units=units, writer=library)
    if fields["positions"].shape[1] == 0:
        raise MarkerDataError(f"{path}: zero markers on {topic}")
    if not (fields["visible"].any() or (fields.get("filled") is not None and fields["filled"].any())):
        warnings.warn(f"{path}: no marker is seen in any frame on {topic} (all NaN); read as a capture without "
                      "data", CaptureWarning, stacklevel=2)
    return MarkerStream(meta=meta, **fields)


# --------------------------------------------------------------------------- reading: articap schema
def _articap_header(path: Path, md: dict, rate: float | None) -> dict | None:
    """The articap.* channel metadata, parsed and checked; None when the channel has none."""
    if "articap.version" not in md:
        return None
    try:
        if md["articap.version"] != "1":
            raise CaptureFormatError(f"{path}: articap MCAP version {md['articap.version']!r} is newer "
                                     "than this articap reads (1)")
        labels = json.loads(md["articap.labels"])
        h = {
            "labels": labels,
            "rate": float(md["articap.rate"]),
            "first_frame": int(md["articap.first_frame"]),
            "n_frames": int(md["articap.n_frames"]),
            "residual": md.get("articap.residual", "0") == "1",
            "filled": md.get("articap.filled", "0") == "1",
            "meta": json.loads(md.get("articap.meta", "{}")),
            "t0_ns": int(md["articap.t0_ns"]) if "articap.t0_ns" in md else None,
        }
    except ArticapError:
        raise
    except (KeyError, ValueError, TypeError) as exc:
        raise CaptureFormatError(f"{path}: corrupt articap channel metadata ({_one_line(exc)})") from None
    if not (isinstance(labels, list) and all(isinstance(s, str) for s in labels)):
        raise CaptureFormatError(f"{path}: corrupt articap channel metadata (labels are not a list of str)")
    if not isinstance(h["meta"], dict):
        raise CaptureFormatError(f"{path}: corrupt articap channel metadata (meta is not an object)")
    if not (math.isfinite(h["rate"]) and h["rate"] > 0) or h["n_frames"] < 0:
        raise CaptureFormatError(f"{path}: corrupt articap channel metadata (rate {h['rate']}, "
                                 f"{h['n_frames']} frames)")
    if len(set(labels)) != len(labels):
        dup = sorted({s for s in labels if labels.count(s) > 1})
        raise MarkerDataError(f"{path}: duplicate marker labels {dup}")
    if rate is not None and not math.isclose(rate, h["rate"], rel_tol=1e-9):
        raise MarkerDataError(f"{path}: the file records a rate of {h['rate']:g} Hz, not the {rate:g} Hz asked for")
    return h


def _decode_articap(path: Path, h: dict, msgs) -> dict:
    T, M = h["n_frames"], len(h["labels"])
    if T == 0:
        raise MarkerDataError(f"{path}: zero frames")
    rows = sum(_HEAD.unpack_from(m.data)[4] for m in msgs if len(m.data) >= _HEAD.size)
    if rows != T:  # checked before allocating T frames
        raise CaptureFormatError(f"{path}: articap chunks hold {rows} frames, the channel records {T}")
    pos = np.full((T, M, 3), np.nan)
    vis = np.zeros((T, M), bool)
    filled = np.zeros((T, M), bool)
    res = np.full((T, M), np.nan) if h["residual"] else None
    covered = np.zeros(T, bool)
    want = (_FLAG_RESIDUAL if h["residual"] else 0) | (_FLAG_FILLED if h["filled"] else 0)
    for m in msgs:
        buf = m.data
        if len(buf) < _HEAD.size:
            raise CaptureFormatError(f"{path}: corrupt articap chunk ({len(buf)} bytes)")
        magic, version, flags, r0, n, m_ = _HEAD.unpack_from(buf)
        if magic != _MAGIC or version != 1 or flags != want or m_ != M or n == 0:
            raise CaptureFormatError(f"{path}: corrupt articap chunk header at frame row {r0}")
        if r0 < 0 or r0 + n > T:
            raise CaptureFormatError(f"{path}: articap chunk rows {r0}..{r0 + n - 1} outside 0..{T - 1}")
        nb = (n * M + 7) // 8
        size = _HEAD.size + n * M * 24 + (n * M * 8 if res is not None else 0) + nb * (2 if flags & 2 else 1)
        if len(buf) != size:
            raise CaptureFormatError(f"{path}: corrupt articap chunk at row {r0} ({len(buf)} bytes, "
                                     f"expected {size})")
        if covered[r0:r0 + n].any():
            raise CaptureFormatError(f"{path}: articap chunks overlap at rows {r0}..{r0 + n - 1}")
        covered[r0:r0 + n] = True
        o = _HEAD.size
        pos[r0:r0 + n] = np.frombuffer(buf, "<f8", n * M * 3, o).reshape(n, M, 3)
        o += n * M * 24
        if res is not None:
            res[r0:r0 + n] = np.frombuffer(buf, "<f8", n * M, o).reshape(n, M)
            o += n * M * 8
        vis[r0:r0 + n] = np.unpackbits(np.frombuffer(buf, np.uint8, nb, o), count=n * M).reshape(n, M)
        o += nb
        if flags & _FLAG_FILLED:
            filled[r0:r0 + n] = np.unpackbits(np.frombuffer(buf, np.uint8, nb, o), count=n * M).reshape(n, M)
    if not covered.all():
        gone = np.flatnonzero(~covered)
        raise CaptureFormatError(f"{path}: articap chunks missing for frame rows {gone[0]}..{gone[-1]}")
    fin = np.isfinite(pos)
    bad = vis & ~(fin[..., 0] & fin[..., 1] & fin[..., 2])
    if bad.any():  # checked here, so that a damaged chunk names the file (MarkerStream would say ValueError)
        t, k = np.argwhere(bad)[0]
        raise CaptureFormatError(f"{path}: corrupt articap chunk: marker {h['labels'][k]} is visible at frame row "
                                 f"{t} but its position is not finite")
    return dict(positions=pos, visible=vis, filled=filled, residual=res, labels=tuple(h["labels"]),
                rate=h["rate"], first_frame=h["first_frame"], meta=h["meta"])


# --------------------------------------------------------------------------- reading: ROS 2 messages
class MarkerFrame(NamedTuple):
    """One Markers message as articap reads it."""

    sec: int
    nanosec: int
    frame_number: int
    keys: list          # raw marker keys: (id_type, marker_index, name) or (subject, marker name)
    xyz: np.ndarray     # (k, 3) float64, the file's unit
    seen: np.ndarray | None = None  # (k,) bool; None: all seen


def _decode_fast_cdr(data: bytes) -> MarkerFrame:
    return MarkerFrame(*_cdr.decode(data))


class MarkerDecoderFactory(DecoderFactory):
    """mcap's decoder plug-in for the marker messages articap decodes itself: mocap4r2 Markers (both
    schema names) in the layout `cdr_markers` codes, decoded to a MarkerFrame, and ROS 1 vicon_bridge
    Markers (`ros1`). Any other schema gets None, for the next factory (mcap-ros2-support's)::

        make_reader(f, decoder_factories=[MarkerDecoderFactory(), mcap_ros2.decoder.DecoderFactory()])

    decoder_for raises ValueError on schema text that is not UTF-8 or that the ROS 1 parser refuses.
    """

    def decoder_for(self, message_encoding, schema):
        if schema is None:
            return None
        if (message_encoding == "cdr" and schema.encoding == "ros2msg"
                and ROS2_MARKER_SCHEMAS.get(schema.name) == "mocap4r2" and _cdr.layout_matches(schema.data.decode())):
            return _decode_fast_cdr
        if message_encoding == "ros1" and schema.encoding == "ros1msg" and schema.name in ROS1_MARKER_SCHEMAS:
            from .ros1 import make_decoder

            return make_decoder(schema.name, schema.data.decode())
        return None


def _decoder(path: Path, channel, schema):
    """The decoder of the channel's messages: MarkerDecoderFactory's, else mcap-ros2-support's."""
    try:
        schema.data.decode()
    except UnicodeDecodeError:
        raise CaptureFormatError(f"{path}: corrupt {schema.name} schema text (not UTF-8)") from None
    try:
        decode = MarkerDecoderFactory().decoder_for(channel.message_encoding, schema)
    except ValueError as exc:  # the ros1 parser's contract on text it cannot use
        raise CaptureFormatError(f"{path}: unreadable {schema.name} schema text ({_one_line(exc)})") from None
    if decode is not None:
        return decode
    from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

    quiet = io.StringIO()  # its msg parser prints to stderr on bad schema text; we raise instead
    try:
        with contextlib.redirect_stderr(quiet), contextlib.redirect_stdout(quiet):
            decode = Ros2DecoderFactory().decoder_for(channel.message_encoding, schema)
    except Exception as exc:  # its parser's classes are private: told apart by _is_ros2_schema_error
        if not _is_ros2_schema_error(exc):
            raise
        raise CaptureFormatError(f"{path}: unreadable {schema.name} schema text ({_one_line(exc)})") from None
    if decode is None:  # not ros2msg schema text under a ROS 2 marker schema name
        raise CaptureFormatError(f"{path}: {schema.name} schema is {schema.encoding!r} text; articap decodes "
                                 "ros2msg (CDR) and ros1msg")
    return decode


def _ros_messages(path: Path, channel, schema, family: str, msgs):
    """A MarkerFrame per message, decoded through mcap's DecoderFactory interface (`_decoder`).

    Damaged schema text or message bytes are a CaptureFormatError naming the file and the message."""
    decode = _decoder(path, channel, schema)
    for i, m in enumerate(msgs):
        try:
            msg = decode(m.data)
        except _MESSAGE_ERRORS as exc:
            raise CaptureFormatError(f"{path}: corrupt {schema.name} message {i} ({_one_line(exc)})") from None
        if not isinstance(msg, MarkerFrame):
            try:
                msg = _marker_fields(msg, family)
            except (AttributeError, TypeError, ValueError) as exc:  # fields missing or of other types
                raise CaptureFormatError(f"{path}: {schema.name} message {i} does not hold Markers as articap "
                                         f"reads them: its schema text differs ({_one_line(exc)})") from None
        yield msg


def _marker_fields(msg, family: str) -> MarkerFrame:
    """The MarkerFrame of a decoded Markers message (a ROS message object); AttributeError /
    TypeError / ValueError when its schema text lacks the fields or types read here."""
    st = msg.header.stamp
    if family == "points":
        return MarkerFrame(int(st.sec), int(st.nanosec), 0, None, _cloud_xyz(msg), None)
    keys, xyz, seen = [], [], []
    for mk in msg.markers:
        if family == "vicon_receiver":   # float32 x_trans, y_trans, z_trans beside the names
            keys.append((getattr(mk, "subject_name", ""), getattr(mk, "marker_name", "")))
            xyz.append((mk.x_trans, mk.y_trans, mk.z_trans))
            seen.append(not getattr(mk, "occluded", False))
            continue
        tr = mk.translation
        if family == "vicon_bridge":
            keys.append((getattr(mk, "subject_name", ""), getattr(mk, "marker_name", "")))
        else:
            index = getattr(mk, "marker_index", getattr(mk, "index", None))
            keys.append((getattr(mk, "id_type", None), None if index is None else int(index),
                         getattr(mk, "marker_name", "")))
        xyz.append((tr.x, tr.y, tr.z))
        seen.append(not getattr(mk, "occluded", False))
    return MarkerFrame(int(st.sec), int(st.nanosec), int(getattr(msg, "frame_number", 0) or 0), keys,
                       np.asarray(xyz, np.float64).reshape(-1, 3), np.asarray(seen, bool))


#: PointField datatypes (sensor_msgs/PointField constants) -> numpy kinds
_POINT_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def _cloud_xyz(msg) -> np.ndarray:
    """(n, 3) float64 of a PointCloud2 message's x, y, z fields (any order, offsets, endianness); points with a
    non-finite coordinate dropped (a cloud that is not dense)."""
    fields = {f.name: f for f in msg.fields}
    if not all(k in fields for k in "xyz"):
        raise ValueError(f"no x, y, z fields (fields: {sorted(fields)})")
    order = ">" if msg.is_bigendian else "<"
    try:
        fmt = [order + _POINT_TYPES[fields[k].datatype] for k in "xyz"]
    except KeyError as exc:
        raise ValueError(f"unknown PointField datatype {exc.args[0]}") from None
    n = int(msg.width) * int(msg.height)
    dt = np.dtype({"names": list("xyz"), "formats": fmt, "offsets": [int(fields[k].offset) for k in "xyz"],
                   "itemsize": int(msg.point_step)})
    data = bytes(msg.data)
    if n * dt.itemsize > len(data):
        raise ValueError(f"{n} points of {dt.itemsize} bytes in {len(data)} bytes of data")
    rec = np.frombuffer(data, dt, count=n)
    xyz = np.stack([rec[k].astype(np.float64) for k in "xyz"], 1)
    return xyz[np.isfinite(xyz).all(1)]


def _decode_ros(path: Path, channel, schema, msgs, h: dict | None, rate: float | None) -> dict:
    family = (ROS1_MARKER_SCHEMAS if schema.encoding == "ros1msg" else ROS2_MARKER_SCHEMAS)[schema.name]
    n = len(msgs)
    stamps = np.zeros(n, np.int64)
    logt = np.fromiter((m.log_time for m in msgs), np.int64, n)
    fnum = np.zeros(n, np.int64)
    col_of_raw: dict = {}   # raw marker key -> column
    col_of: dict = {}       # marker key (str, or (subject, name) for vicon_bridge) -> column
    per_cols, per_xyz = [], []  # per message: visible columns (int array), positions (k, 3)
    per_anon = []               # per message: its unnamed markers' positions (k, 3), anonymous points
    no_anon = np.zeros((0, 3))
    mm = family in _MM_FAMILIES  # millimetres; x / 1000 is the correctly rounded metre value
    for i, (sec, nsec, fn, keys, xyz, seen) in enumerate(_ros_messages(path, channel, schema, family, msgs)):
        stamps[i] = int(sec) * 1_000_000_000 + int(nsec)
        fnum[i] = int(fn)
        if family == "points":   # no identities: linked into trajectories once the frames are in order
            per_cols.append(np.arange(len(xyz)))
            per_xyz.append(xyz)
            continue
        if mm and any(_unnamed(raw) for raw in keys):   # a Vicon bridge's unlabeled markers: no name, no subject
            named = np.array([not _unnamed(raw) for raw in keys], bool)
            ok = np.isfinite(xyz).all(axis=1) & (True if seen is None else seen)
            per_anon.append(xyz[~named & ok] / 1000.0)
            keys, xyz = [k for k, n in zip(keys, named) if n], xyz[named]
            seen = None if seen is None else seen[named]
        else:
            per_anon.append(no_anon)
        get = col_of_raw.get
        cols = [get(raw) for raw in keys]
        if None in cols:
            for j, raw in enumerate(keys):
                if cols[j] is None:
                    key = _marker_key(path, family, raw, i)
                    cols[j] = col_of_raw[raw] = col_of.setdefault(key, len(col_of))
        if len(set(cols)) != len(cols):
            names = {c: k for k, c in col_of.items()}
            dup = sorted({str(names[c]) for c in cols if cols.count(c) > 1})
            raise MarkerDataError(f"{path}: duplicate marker labels {dup} in message {i} "
                                  f"(frame_number {fnum[i]})")
        cols = np.asarray(cols, np.intp)
        keep = np.isfinite(xyz).all(axis=1)
        if seen is not None:
            keep &= seen
        per_cols.append(cols[keep])
        per_xyz.append(xyz[keep] / 1000.0 if mm else xyz[keep])

    labels = _labels(path, family, list(col_of))
    # timestamps -> rows
    t = stamps if (stamps != 0).all() else logt
    order = np.argsort(t, kind="stable")
    t_sorted = t[order]
    if h is not None:
        rate_hz, t0 = h["rate"], (h["t0_ns"] if h["t0_ns"] is not None else int(t_sorted[0]))
    elif rate is not None:
        rate_hz, t0 = float(rate), int(t_sorted[0])
    else:
        steps = np.diff(np.unique(t_sorted))
        if not len(steps):
            raise MarkerDataError(f"{path}: cannot infer the frame rate from {n} message(s) at one time "
                                  "(a single frame, and the file records no rate); in Python pass read_mcap(..., rate=HZ)")
        t0 = int(t_sorted[0])
        rate_hz = _fit_rate(t_sorted - t0, 1e9 / float(np.median(steps)))
    exact = (t - t0).astype(np.float64) * (rate_hz / 1e9)
    if h is None:  # put the frame grid through the middle of the jitter, not through the first stamp
        exact -= np.mean(exact - np.rint(exact))
    rows = np.rint(exact).astype(np.int64)
    if h is None:
        exact -= rows.min()
        rows -= rows.min()
    if rows.min() < 0:
        raise CaptureFormatError(f"{path}: message {int(np.argmin(rows))} is stamped before the first frame")
    T = int(rows.max()) + 1
    if h is not None:
        if T > h["n_frames"]:
            raise CaptureFormatError(f"{path}: message at frame row {T - 1} beyond the {h['n_frames']} frames "
                                     "the file records")
        T = h["n_frames"]
    if T > 50 * n + 1000:
        raise MarkerDataError(f"{path}: {n} messages span {T} frames at {rate_hz:g} Hz: wrong rate or "
                              "corrupt timestamps")
    # two messages on one row: keep one copy of identical repeats, refuse conflicting ones
    keep_msg = np.ones(n, bool)
    by_row = np.argsort(rows, kind="stable")
    for j in np.flatnonzero(rows[by_row][1:] == rows[by_row][:-1]):
        a, b = by_row[j], by_row[j + 1]  # b repeats a's frame (chains compare neighbour to neighbour)
        same_anon = family == "points" or np.array_equal(per_anon[a], per_anon[b])
        if not (np.array_equal(per_cols[a], per_cols[b]) and np.array_equal(per_xyz[a], per_xyz[b]) and same_anon):
            raise MarkerDataError(f"{path}: two messages fall on frame row {rows[a]} (frame_number {fnum[a]} "
                                  f"and {fnum[b]}, stamps {t[a]} and {t[b]} ns at {rate_hz:g} Hz) with "
                                  "different markers")
        keep_msg[b] = False
    if family == "points":
        sel = np.flatnonzero(keep_msg)
        sel = sel[np.argsort(rows[sel], kind="stable")]
        linked, P = link_points([per_xyz[i] for i in sel])
        for i, c in zip(sel, linked):
            per_cols[i] = c
        labels = [anonymous_name(c) for c in range(P)]
    elif any(len(a) for a in per_anon):   # the unnamed markers linked into `*N` trajectories after the named
        sel = np.flatnonzero(keep_msg)
        sel = sel[np.argsort(rows[sel], kind="stable")]
        linked, P = link_points([per_anon[i] for i in sel])
        for i, c in zip(sel, linked):
            if len(c):
                per_cols[i] = np.concatenate([per_cols[i], len(labels) + np.asarray(c, np.intp)])
                per_xyz[i] = np.concatenate([per_xyz[i], per_anon[i]])
        labels = list(labels) + [anonymous_name(c) for c in range(P)]
    # scatter everything once
    final_cols, final_labels = _column_order(labels, h)
    pos = np.full((T, len(final_labels), 3), np.nan)
    vis = np.zeros((T, len(final_labels)), bool)
    sel = np.flatnonzero(keep_msg)
    counts_per = np.fromiter((len(per_cols[i]) for i in sel), np.intp, len(sel))
    if counts_per.sum():
        rr = np.repeat(rows[sel], counts_per)
        cc = final_cols[np.concatenate([per_cols[i] for i in sel])]
        pos[rr, cc] = np.concatenate([per_xyz[i] for i in sel])
        vis[rr, cc] = True
    meta = dict(h["meta"]) if h is not None else {}
    if h is None:  # quality signals: stamps off their frame, frame counters that disagree with stamps
        meta["mcap_timestamp_jitter_frames"] = float(np.max(np.abs(exact - rows)))
        if fnum.any():
            meta["mcap_frame_number_mismatches"] = int(np.count_nonzero(fnum - fnum[order[0]] != rows))
    first_frame = h["first_frame"] if h is not None else int(fnum[order[0]])
    return dict(positions=pos, visible=vis, residual=None, filled=None, labels=tuple(final_labels),
                rate=rate_hz, first_frame=first_frame, meta=meta)


def _fit_rate(dt_ns: np.ndarray, rate0: float) -> float:
    """Frame rate (Hz) of sorted stamps dt_ns (int ns from the first), starting from the median step.

    The median step alone is at the mercy of clock jitter; the slope of frame index against time
    over the whole recording is not. A rate within 0.1% of a whole number of Hz is snapped to it.
    """
    t = dt_ns.astype(np.float64) * 1e-9
    rate = rate0
    if t[-1] > 0:
        for _ in range(2):
            k = np.rint(t * rate)
            tc, kc = t - t.mean(), k - k.mean()
            if (tc @ tc) > 0:
                rate = float((kc @ tc) / (tc @ tc))
        if not (math.isfinite(rate) and rate > 0):
            rate = rate0
    if abs(rate - round(rate)) <= 1e-3 * rate:
        rate = float(round(rate))
    return rate


def _unnamed(raw: tuple) -> bool:
    """A vicon_bridge / vicon_receiver marker key (subject, name) with no name: an unlabeled marker (the bridges
    publish those in the same message, subject and name empty)."""
    return not str(raw[1] or "").strip()


def _marker_key(path: Path, family: str, raw: tuple, i: int):
    """The label key of a raw marker key: (subject, name) for vicon_bridge, a str for mocap4r2."""
    if family in _MM_FAMILIES:
        subject, name = (str(v or "") for v in raw)
        if not name.strip():
            raise MarkerDataError(f"{path}: message {i} has a marker without a marker_name")
        return (subject, name)
    id_type, index, name = raw
    if isinstance(name, bytes):
        try:
            name = name.decode("utf-8")
        except UnicodeDecodeError:
            raise CaptureFormatError(f"{path}: message {i} has a marker name that is not UTF-8") from None
    name = str(name or "")
    if id_type is None:  # older mocap_msgs layouts: a name if there is one, else the index
        id_type = _USE_NAME if name.strip() else _USE_INDEX
    if id_type != _USE_INDEX and name.strip():
        return name
    if index is None or (id_type == _USE_NAME and not name.strip()):
        raise MarkerDataError(f"{path}: message {i} has a marker without a name or an index")
    return f"M{int(index):03d}"


def _labels(path: Path, family: str, keys: list) -> list[str]:
    if family not in _MM_FAMILIES:
        return keys
    names = [k[1] for k in keys]
    if len(set(names)) == len(names):
        return names
    return [f"{s}:{m}" if s else m for s, m in keys]


def _column_order(labels: list[str], h: dict | None):
    """Final label order (the recorded one first, then new labels) and the column of each read label."""
    final = list(h["labels"]) if h is not None else []
    where = {s: i for i, s in enumerate(final)}
    cols = []
    for s in labels:
        if s not in where:
            where[s] = len(final)
            final.append(s)
        cols.append(where[s])
    return np.asarray(cols, np.intp), final

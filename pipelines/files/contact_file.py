"""contact.npz: contact labels, signed distances and interaction fields, written and read in pieces of frames.

The file is a zip of .npy members (np.load opens it and lists them), every (T, V) array cut into chunks of
`chunk_frames` rows (1024) and each chunk stored on its own, deflated, so that a writer holds one piece of
the capture at a time and a reader decodes only the pieces and the arrays it asks for. Every array but the
fields comes back exactly as it was computed (bit for bit); the fields to a micrometre:

* labels (int8: `<side>_part`, `<part>_hand`): the rows as they are (`<key>.<chunk>`; mostly zeros, they
  deflate ~50x).
* signed distances (float32, clamped to +-max_distance_m: `<side>_distance`, `<part>_distance`): only the
  values other than +max_distance_m, i.e. the vertices within the band (and NaN rows, and any clamped
  inside): per row their count (`.count`), their columns as differences within the row (`.col`) and
  their float32 bytes split into byte planes (`.value`, low byte first). The rest of the row is
  +max_distance_m, which is what the solver stores beyond the band anyway.
* interaction fields (float32: `field_*`), the one array not kept bit for bit: rounded to whole micrometres
  (FIELD_STEP_M; every value within 0.5 um of the computed one plus float32's rounding, far below the
  markers' noise; 0, the 0.10 m clamp and NaN come back exactly): each vertex's series over the chunk's
  frames as integer micrometres, differences from the frame before, zigzag-coded and split into byte
  planes (`<key>.<chunk>.um`, uint8 (4, V, n)). A chunk holding a value that cannot be (an infinity, or
  beyond FIELD_LIMIT_M) is stored exactly as the indices are (`<key>.<chunk>`). Exact fields cost ~2.2 bytes
  a value, the noise of the fit in float32's low bits; micrometres ~1.1.
* nearest-vertex indices (int32: `index_*`): each vertex's series over the chunk's frames as differences
  from the frame before (modulo 2**32; an index changes little from one frame to the next at 120 Hz), as
  index + 1 in 16 bits when they fit (`<key>.<chunk>`, uint16 (V, n)), else as uint32 (V, n).

`layout` (a JSON string) names the format, the frames, the chunk length and each array's columns, dtype
and coding; the settings and the frame range (`threshold_m`, `penetration_cutoff_m`, `max_distance_m`,
`frame_start`, `frame_stop`, `articap_version`) are plain 0-d members as before; `field_step_m` in the
layout is the fields' step. Files written before this format (every array whole) are read by the same
reader.

Size (the box of `articap synth`, two hands of 806 vertices, two parts of 930 and 626): 25.7 MB for 4 s
before (386 MB per minute of capture at 120 Hz); the laptop (2704 object vertices) 7.9 MB with the fields
exact (119 MB a minute), 5.1 MB in micrometres (77 MB a minute; 70 MB a minute on a 60 s take). Files of format
"articap-contact-2" (the fields kept exactly, as byte planes of their bit differences) read the same.
"""
from __future__ import annotations

import contextlib
import json
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from articap.errors import ArticapError
from articap.pipelines.files.npz import NPZ_ERRORS, unreadable

FORMAT = "articap-contact-3"
#: the formats this reader reads: every array whole (no layout), -2 (fields exact), -3 (fields in micrometres)
READS = ("articap-contact-2", FORMAT)
#: the step the fields are stored to (whole micrometres) and the largest |value| stored so (else exactly)
FIELD_STEP_M = 1e-6
FIELD_LIMIT_M = 1000.0
_NAN = np.int32(-2**31)   # a NaN field, in micrometres
CHUNK_FRAMES = 1024
LAYOUT = "layout"
#: zlib level of the members: 1 is ~2x faster than 6 here and the file ~5 % larger
LEVEL = 1


def coding(key: str, dtype) -> str:
    """How an array is stored: "sparse" (signed distances), "micro" (fields, in micrometres), "delta"
    (indices), "rows" (the rest)."""
    dtype = np.dtype(dtype)
    if key.endswith("_distance") and dtype == np.float32:
        return "sparse"
    if key.startswith("field_") and dtype == np.float32:
        return "micro"
    if key.startswith(("field_", "index_")) and dtype in (np.dtype(np.float32), np.dtype(np.int32)):
        return "delta"
    return "rows"


def _micrometres(a: np.ndarray) -> np.ndarray | None:
    """float32 (...) -> int32 whole micrometres (NaN -> _NAN), or None if a value cannot be stored so."""
    a64 = np.asarray(a, dtype=np.float64)
    nan = np.isnan(a64)
    if not np.all(nan | (np.abs(a64) <= FIELD_LIMIT_M)):
        return None
    q = np.rint(np.where(nan, 0.0, a64) / FIELD_STEP_M).astype(np.int32)
    q[nan] = _NAN
    return q


def _from_micrometres(q: np.ndarray) -> np.ndarray:
    out = (q / (1.0 / FIELD_STEP_M)).astype(np.float32)
    out[q == _NAN] = np.nan
    return out


def field_as_stored(a) -> np.ndarray:
    """What contact.npz keeps of a field array (float32): its values rounded to whole micrometres (as read
    back); the array itself if a value is beyond FIELD_LIMIT_M or infinite (then stored exactly)."""
    a = np.asarray(a, dtype=np.float32)
    q = _micrometres(a)
    return a.copy() if q is None else _from_micrometres(q)


# -- writing -----------------------------------------------------------------------------------------

class ContactWriter:
    """Write contact.npz piece by piece: add(arrays) with the next rows of every (T, V) array (any number of
    rows a call, the same for every key; the arrays are kept until written, so not changed after), then
    close() (or use it as a context manager). scalars: the 0-d members (the settings, frame_start,
    frame_stop, articap_version); max_distance_m is the fill of the signed distances."""

    def __init__(self, path, frames: int, scalars: dict, *, chunk_frames: int = CHUNK_FRAMES):
        self.path = Path(path)
        self.frames = int(frames)
        self.chunk = int(chunk_frames)
        self.scalars = {k: np.asarray(v) for k, v in scalars.items()}
        self.fill = np.float32(self.scalars["max_distance_m"]) if "max_distance_m" in self.scalars else None
        self.arrays: dict[str, dict] = {}
        self.pending: dict[str, list] = {}
        self.rows = 0        # rows added so far (every key)
        self.written = 0     # rows written in whole chunks
        self.zip = zipfile.ZipFile(self.path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=LEVEL)
        # chunks are coded and deflated on a thread of their own (zlib and numpy's loops release the GIL)
        # while the caller computes its next window: the cores' idle moments take most of that cost
        self._pool = ThreadPoolExecutor(1)
        self._job = None

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        if kind is None:
            self.close()
        else:
            with contextlib.suppress(Exception):   # the caller's error is the one raised
                self._abandon()

    def _member(self, name: str, array: np.ndarray) -> None:
        with self.zip.open(name + ".npy", "w") as fh:
            np.lib.format.write_array(fh, np.asarray(array), allow_pickle=False)

    def add(self, arrays: dict) -> None:
        n = {len(a) for a in arrays.values()}
        if len(n) > 1:
            raise ValueError(f"contact.npz: every array needs the same rows, got {sorted(n)}")
        if not self.arrays:
            for k, a in arrays.items():
                a = np.asarray(a)
                if a.ndim != 2:
                    raise ValueError(f"contact.npz: {k} has shape {a.shape}, expected (frames, columns)")
                code = coding(k, a.dtype)
                if code == "sparse" and self.fill is None:
                    code = "rows"   # no band given: the rows as they are
                self.arrays[k] = {"columns": int(a.shape[1]), "dtype": a.dtype.str, "coding": code}
                self.pending[k] = []
        if set(arrays) != set(self.arrays):
            raise ValueError(f"contact.npz: arrays {sorted(arrays)} after {sorted(self.arrays)}")
        rows = n.pop() if n else 0
        if self.rows + rows > self.frames:
            raise ValueError(f"contact.npz: more than {self.frames} rows")
        for k, a in arrays.items():
            a = np.asarray(a)
            spec = self.arrays[k]
            if a.shape[1] != spec["columns"] or a.dtype.str != spec["dtype"]:
                raise ValueError(f"contact.npz: {k} {a.dtype} {a.shape} after {spec}")
            self.pending[k].append(a)
        self.rows += rows
        while self.rows - self.written >= self.chunk:
            self._flush(self.chunk)

    def _flush(self, n: int) -> None:
        index = self.written // self.chunk
        chunks = {}
        for k in self.arrays:
            parts, got, queue = [], 0, self.pending[k]
            while got < n:
                a = queue.pop(0)
                take = min(len(a), n - got)
                parts.append(a[:take])
                if take < len(a):
                    queue.insert(0, a[take:])
                got += take
            chunks[k] = np.concatenate(parts) if len(parts) > 1 else parts[0]
        self._wait()   # one chunk coded at a time, beside the caller's next window
        self._job = self._pool.submit(self._write_chunk, index, chunks)
        self.written += n

    def _write_chunk(self, index: int, chunks: dict) -> None:
        for k, chunk in chunks.items():
            for suffix, member in encode(chunk, self.arrays[k]["coding"], self.fill).items():
                self._member(f"{k}.{index:05d}{suffix}", member)

    def _wait(self) -> None:
        if self._job is not None:
            job, self._job = self._job, None
            job.result()

    def close(self) -> None:
        if self.zip.fp is None:
            return
        try:
            if self.rows != self.frames:
                raise ValueError(f"contact.npz: {self.rows} rows written of {self.frames}")
            if self.rows > self.written:
                self._flush(self.rows - self.written)
            self._wait()
            for k, v in self.scalars.items():
                self._member(k, v)
            layout = {"format": FORMAT, "frames": self.frames, "chunk_frames": self.chunk, "arrays": self.arrays,
                      "field_step_m": FIELD_STEP_M}
            if self.fill is not None:
                layout["fill"] = float(self.fill)
            self._member(LAYOUT, np.array(json.dumps(layout)))
        finally:
            self._abandon()

    def _abandon(self) -> None:
        """Stop the coding thread (after its chunk) and close the zip."""
        try:
            self._wait()
        finally:
            self._pool.shutdown(wait=True)
            self.zip.close()


def write_contact(path, arrays: dict, *, chunk_frames: int = CHUNK_FRAMES) -> Path:
    """Write whole arrays ((T, V) ones and 0-d scalars) as contact.npz in one call."""
    grid = {k: v for k, v in arrays.items() if np.ndim(v) == 2}
    frames = len(next(iter(grid.values()))) if grid else 0
    with ContactWriter(path, frames, {k: v for k, v in arrays.items() if np.ndim(v) != 2},
                       chunk_frames=chunk_frames) as w:
        if grid:
            w.add(grid)
    return Path(path)


def encode(chunk: np.ndarray, code: str, fill) -> dict[str, np.ndarray]:
    """One chunk (n, V) -> {member suffix: array}."""
    if code == "sparse":
        bits = chunk.view(np.uint32)
        keep = bits != np.float32(fill).view(np.uint32)
        count = keep.sum(axis=1).astype(np.int32)
        r, c = np.nonzero(keep)
        col = c.copy()
        col[1:] -= np.where(r[1:] == r[:-1], c[:-1], 0)   # the first of a row as it is, the others as steps
        wide = chunk.shape[1] > 65536
        return {".count": count, ".col": col.astype(np.uint32 if wide else np.uint16),
                ".value": _planes(bits[keep])}
    if code == "micro":
        q = _micrometres(chunk)
        if q is None:   # a value micrometres cannot hold: this chunk exactly
            return encode(chunk, "delta", fill)
        return {".um": _planes(_zigzag(_steps(np.ascontiguousarray(q.T).view(np.uint32))))}
    if code == "delta":
        bits = chunk.view(np.uint32).T
        if chunk.dtype == np.int32:
            shifted = bits + np.uint32(1)        # -1 (no nearest) -> 0
            if chunk.size == 0 or shifted.max() < 65536:
                return {"": _steps(shifted.astype(np.uint16))}
            return {"": _steps(np.ascontiguousarray(bits))}
        return {"": _planes(_steps(np.ascontiguousarray(bits)))}
    return {"": chunk}


def _steps(u: np.ndarray) -> np.ndarray:
    """(V, n) unsigned: each row's differences from the column before (the first column as it is), modular."""
    d = u.copy()
    d[:, 1:] -= u[:, :-1]
    return d


def _zigzag(u: np.ndarray) -> np.ndarray:
    """uint32 read as int32 -> uint32 with small magnitudes small (0, -1, 1, -2 -> 0, 1, 2, 3)."""
    s = u.view(np.int32)
    return ((s << 1) ^ (s >> 31)).view(np.uint32)


def _unzigzag(z: np.ndarray) -> np.ndarray:
    return (z >> np.uint32(1)) ^ (np.uint32(0) - (z & np.uint32(1)))


def _planes(u: np.ndarray) -> np.ndarray:
    """uint32 (...) -> uint8 (4, ...): byte k of every value together (low byte first)."""
    return np.ascontiguousarray(np.moveaxis(u.astype("<u4").view(np.uint8).reshape(u.shape + (4,)), -1, 0))


def _unplanes(p: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.moveaxis(p, 0, -1)).view("<u4")[..., 0].astype(np.uint32)


def decode(members: dict, code: str, n: int, columns: int, dtype, fill) -> np.ndarray:
    """The inverse of encode: {member suffix: array} -> the chunk (n, columns)."""
    dtype = np.dtype(dtype)
    if code == "sparse":
        count = members[".count"].astype(np.int64)
        steps = members[".col"].astype(np.int64)
        cs = np.cumsum(steps)
        start = np.cumsum(count) - count
        base = np.where(start > 0, cs[np.maximum(start - 1, 0)], 0) if len(cs) else np.zeros(n, np.int64)
        col = cs - np.repeat(base, count)
        row = np.repeat(np.arange(n), count)
        out = np.full((n, columns), np.float32(fill).view(np.uint32), dtype=np.uint32)
        out[row, col] = _unplanes(members[".value"])
        return out.view(dtype)
    if code == "micro" and ".um" in members:
        q = np.cumsum(_unzigzag(_unplanes(members[".um"])), axis=1, dtype=np.uint32).view(np.int32)
        return np.ascontiguousarray(_from_micrometres(q).T).reshape(n, columns)
    if code in ("delta", "micro"):   # a micro chunk stored exactly is a delta one
        m = members[""]
        if m.dtype == np.uint8:    # byte planes of a float32 field
            u = np.cumsum(_unplanes(m), axis=1, dtype=np.uint32)
        elif m.dtype == np.uint16:
            u = np.cumsum(m, axis=1, dtype=np.uint16).astype(np.uint32) - np.uint32(1)
        else:
            u = np.cumsum(m, axis=1, dtype=np.uint32)
        return np.ascontiguousarray(u.T).view(dtype).reshape(n, columns)
    return members[""]


# -- reading -----------------------------------------------------------------------------------------

class ContactFile:
    """contact.npz opened for reading (either format): keys (the (T, V) arrays), frames, scalars (the 0-d
    members), read(key, rows) decoding only the chunks that rows touch, pieces(keys) chunk by chunk.
    A damaged or foreign file is a one-line ArticapError naming it."""

    def __init__(self, path):
        self.path = Path(path)
        try:
            self._z = np.load(self.path, allow_pickle=False)
            names = self._names = set(self._z.files)
            self.layout = json.loads(str(self._z[LAYOUT])) if LAYOUT in names else None
        except NPZ_ERRORS as e:
            raise unreadable(self.path, e) from None
        except json.JSONDecodeError as e:
            raise ArticapError(f"{self.path}: its layout is not JSON ({e})") from None
        if self.layout is not None and self.layout.get("format") not in READS:
            raise ArticapError(f"{self.path}: format {self.layout.get('format')!r}, this articap reads "
                               f"{' and '.join(map(repr, READS))}")
        if self.layout is None:    # every array whole (before the chunked format)
            shapes = {k: self._header(k) for k in names}
            self.keys = [k for k in self._z.files if len(shapes[k][0]) == 2]
            self.scalar_keys = [k for k in self._z.files if len(shapes[k][0]) == 0]
            self.frames = shapes[self.keys[0]][0][0] if self.keys else 0
            self.chunk = CHUNK_FRAMES
            self._shape = {k: shapes[k][0] for k in self.keys}
            self._dtype = {k: shapes[k][1] for k in self.keys}
        else:
            arrays = self.layout["arrays"]
            self.keys = list(arrays)
            self.frames = int(self.layout["frames"])
            self.chunk = int(self.layout["chunk_frames"])
            self._shape = {k: (self.frames, int(a["columns"])) for k, a in arrays.items()}
            self._dtype = {k: np.dtype(a["dtype"]) for k, a in arrays.items()}
            self.scalar_keys = sorted(k for k in names if "." not in k and k != LAYOUT)
        self.scalars = {k: self._get(k) for k in self.scalar_keys}

    def _header(self, key):
        """(shape, dtype) of a member without reading its data."""
        with self._z.zip.open(key + ".npy") as fh:
            version = np.lib.format.read_magic(fh)
            shape, _, dtype = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                               else np.lib.format.read_array_header_2_0)(fh)
        return shape, dtype

    def _get(self, name):
        try:
            return self._z[name]
        except NPZ_ERRORS as e:
            raise unreadable(self.path, e) from None
        except KeyError:
            raise ArticapError(f"{self.path}: lacks {name!r} (a damaged contact.npz?)") from None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self.__dict__.pop("_cache", None)
        self._z.close()

    def __contains__(self, key) -> bool:
        return key in self.keys or key in self.scalar_keys

    def shape(self, key: str) -> tuple:
        return tuple(self._shape[key])

    def chunk_rows(self) -> list[slice]:
        """The file's pieces of rows, in order."""
        return [slice(a, min(a + self.chunk, self.frames)) for a in range(0, self.frames, self.chunk)]

    def _chunk(self, key: str, k: int) -> np.ndarray:
        if self.layout is None:
            return self._whole(key)[k * self.chunk:(k + 1) * self.chunk]
        spec = self.layout["arrays"][key]
        n = min(self.chunk, self.frames - k * self.chunk)
        if spec["coding"] == "sparse":
            suffixes = (".count", ".col", ".value")
        elif spec["coding"] == "micro" and f"{key}.{k:05d}.um" in self._names:
            suffixes = (".um",)
        else:
            suffixes = ("",)
        members = {s: self._get(f"{key}.{k:05d}{s}") for s in suffixes}
        try:
            return decode(members, spec["coding"], n, int(spec["columns"]), spec["dtype"], self.layout.get("fill"))
        except (ValueError, IndexError) as e:
            raise ArticapError(f"{self.path}: chunk {k} of {key} does not decode ({e})") from None

    def _whole(self, key: str) -> np.ndarray:
        """An array of a file in the format before (stored whole), read once and kept while the file is open."""
        cache = self.__dict__.setdefault("_cache", {})
        if key not in cache:
            cache[key] = self._get(key)
        return cache[key]

    def read(self, key: str, rows: slice | None = None) -> np.ndarray:
        """Rows (a slice with step 1; all when None) of one array, decoding only the chunks they touch."""
        if key not in self.keys:
            raise ArticapError(f"{self.path}: lacks {key!r}")
        a, b, _ = (rows or slice(None)).indices(self.frames)
        b = max(a, b)
        if self.layout is None:
            return self._whole(key)[a:b]
        out = np.empty((b - a, self._shape[key][1]), dtype=self._dtype[key])
        for k in range(a // self.chunk, -(-b // self.chunk)):
            lo = k * self.chunk
            c = self._chunk(key, k)
            s, e = max(a, lo), min(b, lo + len(c))
            out[s - a:e - a] = c[s - lo:e - lo]
        return out

    def pieces(self, keys):
        """(rows, {key: rows of that array}) for each of the file's pieces in order (keys the file lacks are
        left out)."""
        keys = [k for k in keys if k in self.keys]
        for k, rows in enumerate(self.chunk_rows()):
            yield rows, {key: self._chunk(key, k) for key in keys}


def read_contact(path, keys=None) -> dict:
    """The arrays `keys` (all when None) of a contact.npz, whole, with its scalars -> {name: array} (what
    np.load gave for the format before; small files and tests)."""
    with ContactFile(path) as f:
        keys = f.keys if keys is None else [k for k in keys if k in f.keys]
        return {**{k: f.read(k) for k in keys}, **f.scalars}

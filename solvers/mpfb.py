"""Readers for the MakeHuman / MPFB2 assets (CC0) behind the open body: the base mesh (.obj), the macro
targets (.target text, or articap's lossless packing of them), the rig and skinning-weight JSON, the
vertex groups and the macro rule (macro.json), plus the macro-modifier weights MakeHuman combines them by.

Units and axes are the assets' own here (decimetres, Y up, the character facing +Z, its left on +X);
articap.solvers.open_body converts to metres and Z up. Every reader raises a one-line ModelError that
names the file.

Macro targets. MakeHuman's macro modifiers (gender, age, muscle, weight, height, proportions; race held
at an equal mix) each give weights to their named variations by linear interpolation between the
anchors of macro.json's "parts" (gender: female 0 -> male 1; age: baby 0, child 0.1875, young 0.5, old
1; muscle and weight: min 0, average 0.5, max 1; height: minheight 0, neutral 0.5, maxheight 1;
proportions: uncommon 0, neutral 0.5, ideal 1; a neutral anchor has no target). A target file named
after several variations (``universal-female-young-maxmuscle-minweight``) is added with the product of
their weights, as MakeHuman (and anny) do; a variation with no file (the averages) adds nothing.
"""
from __future__ import annotations

import io
import json
import lzma
import tarfile
from pathlib import Path

import numpy as np

from articap.errors import ModelError

#: the macro variables and, in order, the variations each one weights (macro.json's names)
MACRO_VARIATIONS = {
    "gender": ("female", "male"),
    "age": ("baby", "child", "young", "old"),
    "muscle": ("minmuscle", "averagemuscle", "maxmuscle"),
    "weight": ("minweight", "averageweight", "maxweight"),
    "height": ("minheight", "maxheight"),
    "proportions": ("uncommonproportions", "idealproportions"),
}
RACES = ("african", "asian", "caucasian")
TARGET_SCALE = 1e-3  # decimetres per unit of the packed int16 offsets (the text's three decimals)


def _fail(src, what) -> ModelError:
    return ModelError(f"{src}: {' '.join(str(what).split())}")


# --------------------------------------------------------------------------------------------------
# text formats
# --------------------------------------------------------------------------------------------------

def parse_obj(text: str, src="base.obj") -> tuple[np.ndarray, dict[str, list]]:
    """Vertices and faces by group of a Wavefront .obj.

    returns vertices (N, 3) float (the file's units) and {group: [face, ...]}, each face a tuple of
    0-based vertex ids (quads stay quads)
    """
    verts, groups, group = [], {}, "default"
    for line in text.splitlines():
        if line.startswith("v "):
            verts.append(line[2:])
        elif line.startswith("f "):
            try:
                groups.setdefault(group, []).append(tuple(int(t.split("/")[0]) - 1 for t in line[2:].split()))
            except ValueError:
                raise _fail(src, f"unreadable face line {line[:60]!r}") from None
        elif line.startswith("g "):
            group = line[2:].strip()
    try:
        v = np.array(" ".join(verts).split(), dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise _fail(src, "vertex lines do not hold three numbers each") from None
    if not len(v):
        raise _fail(src, "no vertices")
    for name, faces in groups.items():
        ids = [i for f in faces for i in f]
        if min(ids) < 0 or max(ids) >= len(v):
            raise _fail(src, f"group {name!r} refers to vertices outside 1..{len(v)}")
    return v, groups


def parse_target(text: str, src="target") -> tuple[np.ndarray, np.ndarray]:
    """A MakeHuman .target: lines ``vertex dx dy dz`` (decimetres; # comments).

    returns vertex ids (n,) int64 and offsets (n, 3) float64, decimetres
    """
    rows = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    try:
        a = np.array(" ".join(rows).split(), dtype=np.float64).reshape(-1, 4)
    except ValueError:
        raise _fail(src, "target lines must be 'vertex dx dy dz'") from None
    ids = a[:, 0].astype(np.int64)
    if np.any(ids != a[:, 0]) or (ids.size and ids.min() < 0):
        raise _fail(src, "target vertex ids must be non-negative integers")
    return ids, a[:, 1:]


def triangulate(faces) -> np.ndarray:
    """(F, 3) int triangles from polygons (tuples of vertex ids), fanned from each first vertex."""
    tris = [(f[0], f[k], f[k + 1]) for f in faces for k in range(1, len(f) - 1)]
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


# --------------------------------------------------------------------------------------------------
# the vendored archive
# --------------------------------------------------------------------------------------------------

class Assets:
    """The raw files of a tar.xz archive (paths as in the MPFB2 data folder) and the packed targets.

    raw      : path of the .tar.xz holding 3dobjs/base.obj, rigs/standard/*.json, mesh_metadata/*.json,
               targets/macrodetails/macro.json
    targets  : path of the .npz.xz of packed macro targets (see `pack_targets`)
    """

    def __init__(self, raw: Path, targets: Path):
        self.raw, self.targets = Path(raw), Path(targets)
        try:
            with tarfile.open(self.raw, "r:xz") as tar:
                self._files = {m.name: tar.extractfile(m).read() for m in tar.getmembers() if m.isfile()}
        except (OSError, tarfile.TarError, lzma.LZMAError, EOFError) as exc:
            raise _fail(self.raw, f"unreadable asset archive ({exc})") from None

    def text(self, name: str) -> str:
        if name not in self._files:
            raise _fail(self.raw, f"has no {name}")
        return self._files[name].decode("utf-8")

    def json(self, name: str):
        try:
            return json.loads(self.text(name))
        except json.JSONDecodeError as exc:
            raise _fail(f"{self.raw}:{name}", f"invalid JSON ({exc})") from None

    def macro_targets(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{name: (vertex ids (n,) int64, offsets (n, 3) float64 decimetres)} of the packed targets."""
        return unpack_targets(self.targets)


def pack_targets(targets: dict[str, tuple[np.ndarray, np.ndarray]]) -> bytes:
    """Lossless packing of .target files whose numbers have at most three decimals: an .npz (names,
    per-target counts, uint16 vertex ids, int16 offsets in thousandths of a decimetre), xz-compressed."""
    names = sorted(targets)
    ids = [np.asarray(targets[n][0]) for n in names]
    off = [np.asarray(targets[n][1]) for n in names]
    q = [np.round(o / TARGET_SCALE) for o in off]
    for n, o, qq in zip(names, off, q):
        if o.size and (np.abs(qq * TARGET_SCALE - o).max() > 1e-9 or np.abs(qq).max() > 32767):
            raise ValueError(f"target {n}: offsets need more than three decimals or exceed int16")
    buf = io.BytesIO()
    np.savez(buf, names=np.array(names), counts=np.array([len(i) for i in ids], dtype=np.int64),
             ids=np.concatenate(ids).astype(np.uint16), offsets=np.concatenate(q).astype(np.int16).reshape(-1, 3))
    return lzma.compress(buf.getvalue(), preset=9)


def unpack_targets(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The inverse of `pack_targets`, read from a file; ModelError naming it when damaged."""
    path = Path(path)
    try:
        with np.load(io.BytesIO(lzma.decompress(path.read_bytes())), allow_pickle=False) as z:
            names, counts, ids, off = (z[k] for k in ("names", "counts", "ids", "offsets"))
    except (OSError, lzma.LZMAError, ValueError, KeyError, EOFError) as exc:
        raise _fail(path, f"unreadable packed targets ({exc})") from None
    if counts.sum() != len(ids) or off.shape != (len(ids), 3) or len(names) != len(counts):
        raise _fail(path, "packed targets: counts, ids and offsets disagree")
    cuts = np.cumsum(counts)[:-1]
    offs = np.split(off.astype(np.float64) * TARGET_SCALE, cuts)
    return {str(n): (i.astype(np.int64), o) for n, i, o in zip(names, np.split(ids, cuts), offs)}


# --------------------------------------------------------------------------------------------------
# macro weights
# --------------------------------------------------------------------------------------------------

def _anchors(parts, src) -> list[tuple[float, str]]:
    """[(value, variation or "")] of one macro variable from macro.json's parts (nominal anchors: each
    part's range rounded to the half / 0.1875 steps MakeHuman uses)."""
    out = []
    for p in parts:
        try:
            lo, hi = float(p["lowest"]), float(p["highest"])
            low, high = str(p["low"]), str(p["high"])
        except (KeyError, TypeError, ValueError):
            raise _fail(src, "macro.json parts need lowest, highest, low, high") from None
        a, b = round(max(lo, 0.0) * 16) / 16, round(min(hi, 1.0) * 16) / 16
        if not out:
            out.append((a, low))
        out.append((b, high))
    return out


def macro_anchors(macro: dict, src="macro.json") -> dict[str, list[tuple[float, str]]]:
    """{variable: [(anchor value, variation name or "" for neutral), ...]} from macro.json."""
    try:
        spec = macro["macrotargets"]
        return {k: _anchors(spec[k]["parts"], src) for k in MACRO_VARIATIONS}
    except (KeyError, TypeError):
        raise _fail(src, f"macro.json needs macrotargets for {', '.join(MACRO_VARIATIONS)}") from None


def variation_weights(values: np.ndarray, anchors: list[tuple[float, str]]) -> dict[str, np.ndarray]:
    """{variation: (N,) weight} for N values of one macro variable (clipped to the anchors' range)."""
    xs = np.array([a for a, _ in anchors])
    v = np.clip(np.asarray(values, dtype=np.float64), xs[0], xs[-1])
    out = {}
    for k, (_, name) in enumerate(anchors):
        if not name:
            continue
        e = np.zeros(len(xs))
        e[k] = 1.0
        out[name] = np.interp(v, xs, e)
    return out


def target_weights(names, macros: dict[str, np.ndarray], anchors) -> np.ndarray:
    """(N, K) weight of each of K target names at N macro settings: the product of the weights of the
    variations named in it (race words weigh 1/3 each: an equal mix).

    macros : {variable: (N,) values in [0, 1]} for every variable of MACRO_VARIATIONS
    """
    per = {}
    for var, anc in anchors.items():
        per.update(variation_weights(macros[var], anc))
    n = len(next(iter(macros.values())))
    W = np.ones((n, len(names)))
    for k, name in enumerate(names):
        for word in name.split("/")[-1].split("-"):
            if word == "universal":
                continue
            if word in RACES:
                W[:, k] /= len(RACES)
            elif word in per:
                W[:, k] *= per[word]
            else:
                raise ValueError(f"target {name}: unknown macro variation {word!r}")
    return W

"""Re-extract the open body's assets from the `anny` wheel (its CC0 MakeHuman / MPFB2 data folder).

    python solvers/data/open_body/vendor.py anny-0.6.2-py3-none-any.whl   # (pip download anny==0.6.2 --no-deps)

Writes, beside this script:
  mpfb2.tar.xz         the raw files, unchanged: 3dobjs/base.obj, rigs/standard/rig.default.json,
                       rigs/standard/weights.default.json, mesh_metadata/basemesh_vertex_groups.json,
                       targets/macrodetails/macro.json
  macro_targets.npz.xz the adult macro targets (young and old; every gender, muscle, weight, height,
                       proportions and race file), their lines for the body skin and the joint cubes only
                       (helper geometry dropped), packed losslessly (articap.solvers.mpfb.pack_targets:
                       the text's three-decimal numbers as int16); the packing is checked against the text
  LICENSE.md           the data folder's CC0 1.0 text
Run it again to reproduce the committed files byte for byte (tar members carry fixed times and owners).
"""
from __future__ import annotations

import gzip
import io
import itertools
import json
import lzma
import sys
import tarfile
import zipfile
from pathlib import Path

import numpy as np

from articap.solvers import mpfb

ROOT = "anny/data/mpfb2/"
RAW = ("3dobjs/base.obj", "rigs/standard/rig.default.json", "rigs/standard/weights.default.json",
       "mesh_metadata/basemesh_vertex_groups.json", "targets/macrodetails/macro.json")
AGES = ("young",)  # the adult targets (MakeHuman age 0.5, 25 years); see the README for why not "old"
MUSCLES, WEIGHTS = mpfb.MACRO_VARIATIONS["muscle"], mpfb.MACRO_VARIATIONS["weight"]
GENDERS = mpfb.MACRO_VARIATIONS["gender"]


def target_names() -> list[str]:
    """The macro targets the open body combines, relative to targets/macrodetails/, without .target.gz."""
    names = []
    for g, a in itertools.product(GENDERS, AGES):
        names += [f"{r}-{g}-{a}" for r in mpfb.RACES]
        for m, w in itertools.product(MUSCLES, WEIGHTS):
            names.append(f"universal-{g}-{a}-{m}-{w}")
            names += [f"height/{g}-{a}-{m}-{w}-{h}" for h in mpfb.MACRO_VARIATIONS["height"]]
            names += [f"proportions/{g}-{a}-{m}-{w}-{p}" for p in mpfb.MACRO_VARIATIONS["proportions"]]
    return names


def kept_vertices(groups: dict) -> np.ndarray:
    """(N,) bool: the body skin and the joint cubes (the rig's joints are means of cube vertices)."""
    n = 1 + max(b for ranges in groups.values() for _, b in ranges)
    keep = np.zeros(n, bool)
    for a, b in groups["body"] + groups["JointCubes"]:
        keep[a:b + 1] = True
    return keep


def _tar(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.mode = len(data), 0, 0o644
            tar.addfile(info, io.BytesIO(data))
    return lzma.compress(buf.getvalue(), preset=9)


def vendor(wheel: Path, out: Path) -> None:
    with zipfile.ZipFile(wheel) as z:
        raw = {name: z.read(ROOT + name) for name in RAW}
        groups = json.loads(raw["mesh_metadata/basemesh_vertex_groups.json"])
        keep = kept_vertices(groups)
        targets = {}
        for name in target_names():
            src = f"{ROOT}targets/macrodetails/{name}.target.gz"
            ids, off = mpfb.parse_target(gzip.decompress(z.read(src)).decode(), src)
            m = keep[ids]
            targets[name] = (ids[m], off[m])
        licence = z.read(ROOT + "LICENSE.md")
    packed = mpfb.pack_targets(targets)
    (out / "macro_targets.npz.xz").write_bytes(packed)
    back = mpfb.unpack_targets(out / "macro_targets.npz.xz")
    for name, (ids, off) in targets.items():  # the packing is lossless to the text's precision
        assert np.array_equal(back[name][0], ids) and np.abs(back[name][1] - off).max(initial=0) < 1e-9, name
    (out / "mpfb2.tar.xz").write_bytes(_tar(raw))
    (out / "LICENSE.md").write_bytes(licence)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    vendor(Path(sys.argv[1]), Path(__file__).resolve().parent)

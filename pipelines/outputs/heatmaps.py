"""Contact-frequency heatmaps drawn on meshes, as PNG files (headless: matplotlib's Agg canvas).

ARCTIC's figure 3 shows, per vertex, how often it is in contact over a sequence, painted on the hand and
on the object at rest. Drawn here with a small painter's renderer (faces projected orthographically,
sorted back to front, flat-shaded by their normal) on a plain 2D canvas: mplot3d's per-artist depth
sorting draws a mesh's back faces over its front ones.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

#: frequency colour map: 0 (never in contact) to 1 (in contact in every valid frame)
COLORMAP = "YlOrRd"


def principal_views(vertices: np.ndarray, *, turn_deg: float = 25.0, tilt_deg: float = 20.0):
    """Screen axes (right (3,), up (3,)) of a view along the mesh's thinnest principal axis (a hand: its
    palm or back), turned and tilted a little so that depth reads; the opposite view is (-right, up).

    The view is a direction, so the picture is the same for every pose of the mesh in space."""
    v = np.asarray(vertices, dtype=np.float64)
    _, _, axes = np.linalg.svd(v - v.mean(axis=0), full_matrices=False)
    a, b = np.radians(turn_deg), np.radians(tilt_deg)
    right = np.cos(a) * axes[0] + np.sin(a) * axes[2]
    up = np.cos(b) * axes[1] + np.sin(b) * np.cross(right, axes[1])
    return right, up


def draw_mesh(ax, vertices, faces, values, right, up, *, vmax: float = 1.0, colormap=COLORMAP) -> None:
    """Paint `values` (V,) in [0, vmax] on the mesh seen with screen axes (right, up), looking along
    right x up (so the viewer sits on the -view side). colormap: a matplotlib colour map or its name."""
    from matplotlib import colormaps
    from matplotlib.collections import PolyCollection

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    right = right / np.linalg.norm(right)
    up = up - (up @ right) * right
    up = up / np.linalg.norm(up)
    view = np.cross(right, up)   # points away from the viewer
    tri = v[f]                                         # (F, 3, 3)
    xy = np.stack([tri @ right, tri @ up], axis=-1)    # (F, 3, 2)
    depth = (tri @ view).mean(axis=1)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-18)
    shade = 0.35 + 0.65 * np.abs(normal @ view)         # two-sided: winding does not matter for a picture
    value = np.nan_to_num(np.asarray(values, dtype=np.float64)[f].mean(axis=1), nan=0.0)
    cmap = colormaps[colormap] if isinstance(colormap, str) else colormap
    rgba = cmap(np.clip(value / vmax, 0, 1))
    rgba[:, :3] *= shade[:, None]
    order = np.argsort(-depth)                         # far faces first, near ones painted over them
    ax.add_collection(PolyCollection(xy[order], facecolors=rgba[order], edgecolors="none", antialiased=False))
    lo, hi = xy.reshape(-1, 2).min(axis=0), xy.reshape(-1, 2).max(axis=0)
    pad = 0.05 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_axis_off()


def write_heatmap(path, meshes: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], title: str) -> Path:
    """One PNG: each (name, vertices (V, 3), faces (F, 3), frequency (V,)) drawn from both sides of its
    thinnest axis, one column per mesh, with a shared colour bar. Written atomically."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    from articap.capture.formats.atomic import atomic_path

    fig = Figure(figsize=(3.2 * len(meshes) + 1.0, 6.4), dpi=100)
    axes = fig.subplots(2, len(meshes), squeeze=False)
    for col, (name, verts, faces, freq) in enumerate(meshes):
        right, up = principal_views(verts)
        for row, sign in enumerate((1.0, -1.0)):
            draw_mesh(axes[row, col], verts, faces, freq, sign * right, up)
        seen = np.asarray(freq, dtype=np.float64)
        axes[0, col].set_title(f"{name}\nmax {np.nanmax(seen) if seen.size else 0:.2f}", fontsize=9)
    norm = Normalize(0.0, 1.0)
    bar = fig.colorbar(ScalarMappable(norm=norm, cmap=COLORMAP), ax=axes.ravel().tolist(), shrink=0.8)
    bar.set_label("contact frequency (fraction of valid frames)")
    fig.suptitle(title, fontsize=10)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path

"""Mesh topology for the prepared surfaces: consistent winding, boundary loops closed by fan caps, shells.

`SurfaceTopology.from_faces` is computed once per mesh, from its faces alone, and holds for every pose:
* winding made consistent per connected component (a breadth-first walk over shared edges): a mesh
  whose faces are flipped here and there still has one inside;
* boundary loops closed by a fan cap about the loop's centroid (MANO is open at the wrist; the cap vertex
  is the mean of the loop, so it follows any pose): the winding number needs closed shells;
* shells = connected components (faces joined across manifold edges and through shared vertices), each
  with a watertight flag: a shell that is not watertight after capping (a non-manifold edge, a loop that
  cannot be capped) is flagged so that the caller can say which mesh it is.

Which way is out is left to each pose (articap.geometry.surfaces: the sign of each shell's volume), so
faces that all point inward, or a whole inverted component, still give the right sign.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from articap.geometry.checks import checked


@dataclass(frozen=True, eq=False)
class SurfaceTopology:
    """faces : (F, 3) int, consistently wound per component, cap faces appended (they use cap vertices)
    n_vertices : vertices of the input mesh; cap vertex c (>= n_vertices) is the mean of cap_loops[c - n_vertices]
    shell_of_face : (F,) int; n_shells : int; watertight : (n_shells,) bool
    vertex_shell : (n_vertices,) int, shell of each input vertex (-1 if in no face)
    edges : (E, 2) int, the unique edges between input vertices (the vertex graph)
    name : str; reoriented : int, faces flipped to make the winding consistent
    """

    faces: np.ndarray
    n_vertices: int
    cap_loops: tuple
    shell_of_face: np.ndarray
    n_shells: int
    watertight: np.ndarray
    vertex_shell: np.ndarray
    edges: np.ndarray
    name: str
    reoriented: int

    @property
    def n_total(self) -> int:
        return self.n_vertices + len(self.cap_loops)

    def with_caps(self, vertices: np.ndarray) -> np.ndarray:
        """(..., V, 3) -> (..., V + caps, 3): the cap centres appended."""
        v = checked(vertices, "vertices", ("...", self.n_vertices, 3))
        if not self.cap_loops:
            return v
        caps = np.stack([v[..., loop, :].mean(axis=-2) for loop in self.cap_loops], axis=-2)
        return np.concatenate([v, caps], axis=-2)

    @classmethod
    def from_faces(cls, faces, n_vertices: int, name: str = "mesh") -> "SurfaceTopology":
        """faces (F, 3) int, vertex ids in [0, n_vertices); name: the mesh's, for messages."""
        faces = checked(faces, "faces", ("F", 3), dtype=np.int64).copy()
        if len(faces) == 0:
            raise ValueError(f"Expected `faces` to hold at least one face, got {faces.shape}")
        if faces.min() < 0 or faces.max() >= n_vertices:
            raise ValueError(f"`faces` must hold vertex ids in [0, {n_vertices}) (`n_vertices`), "
                             f"got {faces.min()}..{faces.max()}")
        faces, flipped = _consistent_winding(faces)
        loops, ok = _boundary_loops(faces)
        cap_faces = []
        for i, loop in enumerate(loops):
            c = n_vertices + i
            nxt = np.roll(loop, -1)
            cap_faces.append(np.c_[nxt, loop, np.full(len(loop), c)])  # traverses each boundary edge backwards
        all_faces = np.concatenate([faces] + cap_faces) if cap_faces else faces
        neighbour, bad_edge_face = _neighbours(all_faces)
        n_shells, shell_of_face = _face_components(all_faces, neighbour)
        watertight = np.ones(n_shells, dtype=bool)
        watertight[np.unique(shell_of_face[bad_edge_face])] = False
        if not ok:
            watertight[:] = False
        vertex_shell = np.full(n_vertices, -1, dtype=np.int64)
        orig = all_faces < n_vertices
        vertex_shell[all_faces[orig]] = np.broadcast_to(shell_of_face[:, None], all_faces.shape)[orig]
        e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        edges = np.unique(e, axis=0)
        return cls(faces=all_faces, n_vertices=int(n_vertices), cap_loops=tuple(loops), shell_of_face=shell_of_face,
                   n_shells=n_shells, watertight=watertight, vertex_shell=vertex_shell,
                   edges=edges, name=name, reoriented=flipped)


def _half_edges(faces):
    """(3F, 2) directed edges (f[k], f[k+1]) in face-major order."""
    return faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)


def _edge_groups(faces):
    he = _half_edges(faces)
    key = np.sort(he, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return he, inv.ravel(), counts


def _consistent_winding(faces):
    """Flip faces so that neighbours across manifold edges traverse the edge in opposite directions."""
    he, inv, counts = _edge_groups(faces)
    order = np.argsort(inv, kind="stable")
    starts = np.r_[0, np.cumsum(counts)]
    manifold = np.nonzero(counts == 2)[0]
    h1, h2 = order[starts[manifold]], order[starts[manifold] + 1]
    f1, f2 = h1 // 3, h2 // 3
    same = he[h1, 0] == he[h2, 0]  # both traverse it a -> b: one of them must flip
    adj = [[] for _ in range(len(faces))]
    for a, b, s in zip(f1.tolist(), f2.tolist(), same.tolist()):
        adj[a].append((b, s))
        adj[b].append((a, s))
    flip = np.full(len(faces), -1, dtype=np.int8)
    for seed in range(len(faces)):
        if flip[seed] >= 0:
            continue
        flip[seed] = 0
        queue = deque([seed])
        while queue:
            f = queue.popleft()
            for g, s in adj[f]:
                if flip[g] < 0:
                    flip[g] = flip[f] ^ int(s)
                    queue.append(g)
    out = faces.copy()
    fl = flip == 1
    out[fl] = out[fl][:, ::-1]
    return out, int(fl.sum())


def _boundary_loops(faces):
    """Boundary loops (arrays of vertex ids in the faces' direction) and whether every loop closed cleanly."""
    he, inv, counts = _edge_groups(faces)
    boundary = he[counts[inv] == 1]
    if len(boundary) == 0:
        return [], True
    nxt = {}
    ok = True
    for a, b in boundary.tolist():
        if a in nxt:
            ok = False  # a vertex where two boundary loops touch: cap what closes, flag the mesh
        nxt[a] = b
    loops, seen = [], set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if v == start and len(loop) >= 3:
            loops.append(np.array(loop, dtype=np.int64))
        else:
            ok = False
    return loops, ok


def _neighbours(faces):
    """(F, 3) face across each edge (-1 if none or non-manifold) and the faces touching a bad edge."""
    he, inv, counts = _edge_groups(faces)
    order = np.argsort(inv, kind="stable")
    starts = np.r_[0, np.cumsum(counts)]
    nb = np.full(3 * len(faces), -1, dtype=np.int64)
    m = np.nonzero(counts == 2)[0]
    h1, h2 = order[starts[m]], order[starts[m] + 1]
    opposite = he[h1, 0] != he[h2, 0]
    nb[h1[opposite]] = h2[opposite] // 3
    nb[h2[opposite]] = h1[opposite] // 3
    bad = nb.reshape(-1, 3) < 0
    return nb.reshape(-1, 3), np.nonzero(bad.any(axis=1))[0]


def _face_components(faces, neighbour):
    f = np.repeat(np.arange(len(faces)), 3)
    g = neighbour.ravel()
    keep = g >= 0
    # faces sharing a vertex across a non-manifold edge still belong together: join through vertices too
    n_v = faces.max() + 1
    rows = np.r_[f[keep], np.repeat(np.arange(len(faces)), 3)]
    cols = np.r_[g[keep], len(faces) + faces.ravel()]
    n = len(faces) + n_v
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    n_comp, labels = connected_components(graph, directed=False)
    face_labels = labels[: len(faces)]
    _, shell = np.unique(face_labels, return_inverse=True)
    return int(shell.max()) + 1, shell.ravel()

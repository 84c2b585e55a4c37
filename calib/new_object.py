"""A new object's marker layout from a static capture (`articap new-object`): the static pose, the canonical
frame from the base markers, and the registration of the markers to the part meshes.

1. Static pose: the per-marker median over the rows N - 5 .. N + 5 (default N: the stillest such window
   in which every marker is seen); a marker moving more than STATIC_MM within it is refused.
2. Without meshes, the canonical frame is defined by the base markers, in the order given:
      origin  the mean of the base markers
      z       the normal of their best-fit plane, on the side from which base markers 1 -> 2 (-> 3 ...)
              turn counterclockwise about the origin
      x       towards the first base marker (its direction from the origin, projected into that plane)
      y       z x x (right-handed)
   The static pose is articulation 0 of the moving part.
3. With meshes, the canonical frame is the meshes' own (as scanned, articulation 0): one rigid transform
   puts every marker centre `offset` (the marker radius, 1.5 mm by default) outside its part's surface,
   found by ICP from many starting rotations (point to offset surface, Gauss-Newton on the point-to-plane
   distances, closest points and normals by libigl's signed distance, which is faster on this call than
   articap's own kernel: bench/bench_new_object.py), all starts batched. The fit RMS is |distance - offset| over
   the markers. A mesh that looks the same after a rotation (a plain box) fits its markers in several
   poses equally well; `Registration.ambiguous_mm` says how far apart the two best distinct fits put them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from articap.errors import CalibrationError
from articap.geometry.rotations import axis_angle_to_matrix

#: rows either side of the static frame
HALF_WINDOW = 5
#: a marker farther than this (mm) from its median within the window is not static
STATIC_MM = 2.0
#: two fits whose markers lie less than this (mm) apart are the same pose
SAME_POSE_MM = 2.0


def static_pose(positions, *, row: int | None = None, labels=(), where: str = "capture",
                half_window: int = HALF_WINDOW, first_frame: int = 0) -> tuple[np.ndarray, int]:
    """Marker positions of a static stretch: the median over rows row - half_window .. row + half_window.

    positions : (T, M, 3) float metres, NaN where unseen ; row : 0-based, or None for the stillest window
    in which every marker is seen. -> ((M, 3) metres, the row used). Errors name the capture, the frame (in
    the capture's own numbers, first_frame + row) and the marker.
    """
    x = np.asarray(positions, dtype=np.float64)
    T, M, _ = x.shape
    labels = list(labels) or [f"marker {j}" for j in range(M)]
    seen = np.isfinite(x).all(axis=2)
    if row is None:
        row = _stillest_row(x, seen, half_window)
        if row is None:
            raise CalibrationError(f"{where}: no {2 * half_window + 1} rows in which every one of "
                                   f"{', '.join(labels)} is seen; give --frame N")
    if not 0 <= row < T:
        raise CalibrationError(f"{where}: --frame {row} is not a row of this capture (0..{T - 1}, its frames "
                               f"{first_frame}..{first_frame + T - 1})")
    win = slice(max(0, row - half_window), min(T, row + half_window + 1))
    n_seen = seen[win].sum(axis=0)
    unseen = [lab for lab, n in zip(labels, n_seen) if n == 0]
    if unseen:
        raise CalibrationError(f"{where}: frame {first_frame + row} (row {row}): markers {unseen} are not seen within "
                               f"{half_window} rows of it; choose another --frame")
    med = np.nanmedian(x[win], axis=0)
    far = np.nanmax(np.linalg.norm(x[win] - med, axis=2), axis=0) * 1000.0
    if far.max() > STATIC_MM:
        j = int(np.argmax(far))
        raise CalibrationError(f"{where}: frame {first_frame + row} (row {row}): marker {labels[j]} moves {far[j]:.1f} mm "
                               f"within {half_window} rows (over {STATIC_MM:g} mm: not a static frame); "
                               "choose a still --frame")
    return med, row


def _stillest_row(x, seen, h):
    """The row whose window (+- h rows) sees every marker throughout and moves least, or None."""
    T = len(x)
    if T < 2 * h + 1:
        return None
    full = seen.all(axis=1)
    ok = np.convolve(full, np.ones(2 * h + 1), "valid") == 2 * h + 1          # (T - 2h,) windows
    if not ok.any():
        return None
    step = np.zeros(T)
    step[1:] = np.nan_to_num(np.linalg.norm(np.diff(x, axis=0), axis=2).max(axis=1), nan=1e9)
    motion = np.convolve(step, np.ones(2 * h), "valid")[1:]     # the 2h steps inside the window of row i + h
    motion = np.where(ok, motion, np.inf)
    return int(np.argmin(motion)) + h


def base_frame(base) -> tuple[np.ndarray, np.ndarray]:
    """The canonical frame of the module doc from the base markers (B, 3) in world metres, in the order given.

    -> R (3, 3), t (3,) with canonical = world @ R.T + t. Collinear markers are a CalibrationError."""
    b = np.asarray(base, dtype=np.float64)
    c = b.mean(axis=0)
    u = b - c
    _, s, vt = np.linalg.svd(u)
    if len(b) < 3 or s[1] < 1e-3:
        raise CalibrationError(f"the {len(b)} base markers are collinear (spread {s[1] * 1000 if len(s) > 1 else 0:.1f} "
                               "mm off their line): their frame is undetermined")
    z = vt[2]
    turn = np.cross(u, np.roll(u, -1, axis=0)).sum(axis=0)   # 1 -> 2 -> ... -> 1: the polygon's area vector
    if turn @ z < 0:
        z = -z
    x = u[0] - (u[0] @ z) * z
    if np.linalg.norm(x) < 1e-6:
        raise CalibrationError("the first base marker sits on the base markers' centre: list another first")
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return R, -R @ c


@dataclass(frozen=True)
class Registration:
    """The rigid transform putting markers `offset` off their parts' meshes.

    R (3, 3), t (3,) : canonical = world @ R.T + t ; rms_mm : float, RMS of |distance - offset| over markers
    residual_mm : (M,) float signed distance minus offset per marker, mm (negative: too close or inside)
    ambiguous_mm : float, how far apart (largest marker displacement, mm) the best fit and the best
        distinct other fit put the markers, when that other fit is nearly as good (RMS within 0.2 mm or
        25 %); NaN when the best fit stands alone
    """

    R: np.ndarray
    t: np.ndarray
    rms_mm: float
    residual_mm: np.ndarray
    ambiguous_mm: float


def register_to_meshes(points, parts, meshes: dict, *, offset: float, iterations: int = 60,
                       starts: int = 96, seed: int = 0, residual=None) -> Registration:
    """Rigidly register markers to part meshes (module doc, step 3).

    points : (M, 3) float world metres ; parts : (M,) part of each marker ; meshes : {part: trimesh.Trimesh}
    for every part in `parts` (canonical frame) ; offset : metres from surface to marker centre.
    starts : initial rotations (the 24 of the cube, then random ones, from `seed`), each run `iterations` times.
    residual : None (libigl's, igl_residual) or a callable (x (S, M, 3), parts, offset) -> (signed distance
    minus offset (S, M), unit outward normals (S, M, 3)) (bench/bench_new_object.py gives articap's kernel, to
    compare).
    """
    from scipy.spatial.transform import Rotation

    p = np.asarray(points, dtype=np.float64)
    parts = np.asarray(parts)
    _offset_residual = residual or igl_residual(meshes)
    meshes = {q: meshes[q] for q in np.unique(parts)}
    R0 = Rotation.create_group("O").as_matrix()
    if starts > len(R0):
        R0 = np.concatenate([R0, Rotation.random(starts - len(R0), random_state=seed).as_matrix()])
    centre = np.concatenate([np.asarray(meshes[q].vertices) for q in np.unique(parts)]).mean(axis=0)
    R, t = R0, centre - (p.mean(axis=0) @ R0.transpose(0, 2, 1))     # marker centroid on the mesh centre
    for _ in range(iterations):   # Gauss-Newton, point to offset surface (point-to-plane: fast, lets markers slide)
        x = p @ R.transpose(0, 2, 1) + t[:, None]                     # (S, M, 3) canonical guesses
        r, n = _offset_residual(x, parts, offset)
        J = np.concatenate([np.cross(x, n), n], axis=2)               # d r / d (omega, delta), (S, M, 6)
        H = np.einsum("smi,smj->sij", J, J)
        lam = 1e-4 * np.trace(H, axis1=1, axis2=2) / 6 + 1e-12         # damping: few markers may leave a slide free
        step = -np.linalg.solve(H + lam[:, None, None] * np.eye(6), np.einsum("smi,sm->si", J, r)[..., None])[..., 0]
        # far from a fit the linearisation overshoots: at most 0.2 rad and 1 cm per step
        step *= np.minimum(1.0, np.minimum(0.2 / (np.linalg.norm(step[:, :3], axis=1) + 1e-300),
                                           0.01 / (np.linalg.norm(step[:, 3:], axis=1) + 1e-300)))[:, None]
        dR = axis_angle_to_matrix(step[:, :3])
        R, t = dR @ R, np.einsum("sij,sj->si", dR, t) + step[:, 3:]
        if np.abs(step).max() < 1e-9:
            break
    x = p @ R.transpose(0, 2, 1) + t[:, None]
    res, _ = _offset_residual(x, parts, offset)
    rms = np.sqrt(np.mean(res**2, axis=1))
    order = np.argsort(rms)
    best = order[0]
    apart = np.linalg.norm(x - x[best], axis=2).max(axis=1)          # (S,) largest marker displacement
    close = (rms <= max(rms[best] * 1.25, rms[best] + 2e-4)) & (apart > SAME_POSE_MM / 1000)
    ambiguous = float(apart[close].min() * 1000) if close.any() else float("nan")
    return Registration(R=R[best], t=t[best], rms_mm=float(rms[best] * 1000), residual_mm=res[best] * 1000,
                        ambiguous_mm=ambiguous)


def igl_residual(meshes: dict):
    """For guesses x (S, M, 3): signed distance to each marker's part minus offset (S, M) metres (negative: too
    close or inside) and the unit outward normal at the closest surface point (S, M, 3), by libigl's
    signed_distance (pseudonormal). Kept over articap's own kernel here because it is faster on this call
    (bench/bench_new_object.py; README, new-object)."""
    def residual(x, parts, offset):
        import igl

        res = np.empty(x.shape[:2])
        nrm = np.empty_like(x)
        for q in np.unique(parts):
            m = parts == q
            V = np.asarray(meshes[q].vertices, dtype=np.float64)
            F = np.asarray(meshes[q].faces, dtype=np.int64)
            d, _, _, normal = igl.signed_distance(x[:, m].reshape(-1, 3), V, F,
                                                  sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)
            nrm[:, m] = (normal / np.linalg.norm(normal, axis=1, keepdims=True)).reshape(len(x), -1, 3)
            res[:, m] = (d - offset).reshape(len(x), -1)
        return res, nrm
    return residual

"""Rotation-axis calibration of a one-axis articulated object (the method of the ARCTIC supplement).

From a calibration capture in which the object is articulated through its range:
1. every frame is canonicalised by the base markers (Kabsch onto their canonical positions), so the
   base is still and the moving markers turn about one axis;
2. a circle is fitted to each moving marker's canonical trajectory (plane by SVD, circle least
   squares in that plane), its centre brought back to 3D;
3. a 3D line is fitted through the centres (or, when the centres bunch together along the axis,
   through their mean along the mean circle normal);
4. axis and per-frame angles are refined jointly (articap.calib.refine, casadi + Gauss-Newton);
5. (polish) the frames are canonicalised again by the joint pose of all markers about that axis, and
   step 4 is repeated: block-coordinate descent on the full problem, which matters when the base
   markers are nearly collinear (a scissors half).
The sign of d is chosen so the calibration's articulation is mostly positive (opening positive).

Pure functions: arrays in, an AxisCalibration out; articap.pipelines.files.project reads and writes calib.json
(AxisCalibration.to_dict / from_dict are its content).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from articap.capture.layout import object_markers_digest
from articap.capture.summary import frame_ranges
from articap.errors import CalibrationError
from articap.geometry.fits import closest_point_on_line, fit_circle_3d, fit_line
from articap.geometry.kabsch import MIN_SPREAD, to_canonical
from articap.solvers.object_solve import refine_pose
from articap.solvers.rigid import solve_rigid

from .refine import refine_axis

MIN_RANGE_DEG = 10.0
#: a moving marker closer than this to the axis carries no angle: metres
ON_AXIS_RADIUS = 0.005
#: fraction of frames that must see >= 3 base markers
MIN_BASE_FRACTION = 0.5
#: RMS marker residual (mm) above which the motion is not one rigid hinge: a wrong object.json or
#: mislabelled markers. Optical noise gives 0.3-1 mm; spikes and swaps are rejected before the RMS.
MAX_RMS_MM = 3.0


@dataclass(frozen=True, eq=False)
class AxisCalibration:
    """Result of an axis calibration (everything in the object's canonical frame, metres, radians).

    axis_point : (3,) the axis point closest to the canonical origin ; axis_direction : (3,) unit
    rms_mm : float, RMS 3D residual of the moving markers after refinement
    range_deg : float, articulation range seen in the calibration (max - min)
    angles : (T,) float radians, per-frame articulation of the calibration capture (NaN unused)
    marker_circle_rms_mm / marker_rms_mm / marker_radius_mm : dict label -> float
    frames_used : (T,) bool ; rest : "object.json" or "frame N"
    moving_rest : dict label -> (3,) canonical rest position the angles are measured from (object.json's,
        or the rest frame's); the per-frame solve uses the same ones so its angles agree with the calibration
    arctic_rotation (3,3), arctic_translation (3,): A(x) = A_R x + A_t takes the axis to ARCTIC's
        convention (through the origin, along -z)
    object_markers : {label: (part, (3,) canonical position)} the object.json markers it was fitted for, and
    markers_digest : their articap.capture.layout.object_markers_digest ("" when unknown: older calib.json);
        after object.json changes, `stale_markers` says which markers moved
    """

    axis_point: np.ndarray
    axis_direction: np.ndarray
    rms_mm: float
    range_deg: float
    angles: np.ndarray
    marker_circle_rms_mm: dict
    marker_rms_mm: dict
    marker_radius_mm: dict
    frames_used: np.ndarray
    rest: str
    iterations: int
    moving_rest: dict = field(default_factory=dict)
    arctic_rotation: np.ndarray = field(default=None)
    arctic_translation: np.ndarray = field(default=None)
    object_markers: dict = field(default_factory=dict)
    markers_digest: str = ""

    def __post_init__(self):
        if self.arctic_rotation is None:
            A_R, A_t = arctic_transform(self.axis_point, self.axis_direction)
            object.__setattr__(self, "arctic_rotation", A_R)
            object.__setattr__(self, "arctic_translation", A_t)

    def to_dict(self) -> dict:
        """JSON-ready dict (the content of calib.json)."""
        used = self.frames_used
        a = self.angles[used]
        return {
            "axis_point": [float(x) for x in self.axis_point],
            "axis_direction": [float(x) for x in self.axis_direction],
            "units": "metres, canonical object frame; angles right-handed about axis_direction",
            "rms_mm": float(self.rms_mm),
            "range_deg": float(self.range_deg),
            "angle_min_deg": float(np.degrees(a.min())) if len(a) else None,
            "angle_max_deg": float(np.degrees(a.max())) if len(a) else None,
            "marker_circle_rms_mm": {k: float(v) for k, v in self.marker_circle_rms_mm.items()},
            "marker_rms_mm": {k: float(v) for k, v in self.marker_rms_mm.items()},
            "marker_radius_mm": {k: float(v) for k, v in self.marker_radius_mm.items()},
            "frames_total": int(len(used)),
            "frames_used": int(used.sum()),
            "frames_unused": frame_ranges(~used),
            "rest": self.rest,
            "moving_rest": {k: [float(x) for x in v] for k, v in self.moving_rest.items()},
            "iterations": int(self.iterations),
            "arctic_transform": {
                "rotation": [[float(x) for x in row] for row in self.arctic_rotation],
                "translation": [float(x) for x in self.arctic_translation],
                "meaning": "x_arctic = rotation @ x_canonical + translation; the axis becomes the line through the origin along -z",
            },
            "object_markers": {k: {"part": part, "position": [float(x) for x in pos]}
                               for k, (part, pos) in self.object_markers.items()},
            "object_markers_digest": self.markers_digest,
        }

    def stale_markers(self, obj) -> list[str] | None:
        """None when this calibration was fitted for obj's markers (or does not know what it was fitted for),
        else what changed, one phrase per marker ("box_m2 moved 10.0 mm", "box_b5 added", ...)."""
        if not self.markers_digest or self.markers_digest == object_markers_digest(
                obj.marker_labels, obj.marker_parts, obj.marker_positions):
            return None
        now = dict(zip(obj.marker_labels, zip(obj.marker_parts, obj.marker_positions)))
        out = [f"{k} removed" for k in self.object_markers if k not in now]
        for k, (part, pos) in now.items():
            if k not in self.object_markers:
                out.append(f"{k} added")
                continue
            was_part, was = self.object_markers[k]
            if was_part != part:
                out.append(f"{k} moved to the {part} part")
            elif np.linalg.norm(np.asarray(pos) - was) > 1e-6:
                out.append(f"{k} moved {np.linalg.norm(np.asarray(pos) - was) * 1000:.1f} mm")
        return out or ["the markers changed"]

    @classmethod
    def from_dict(cls, spec: dict, *, where: str = "calib.json") -> "AxisCalibration":
        """Read back `to_dict`'s output (only axis and ARCTIC transform are needed to solve)."""
        try:
            p, d = spec["axis_point"], spec["axis_direction"]
        except (KeyError, TypeError):
            raise CalibrationError(f"{where}: needs numeric 'axis_point' and 'axis_direction'") from None
        p, d = axis_line(p, d, where=where, names=("'axis_point'", "'axis_direction'"), unit=True)
        A_R = A_t = None
        if isinstance(spec.get("arctic_transform"), dict):
            try:
                A_R = np.asarray(spec["arctic_transform"]["rotation"], dtype=np.float64).reshape(3, 3)
                A_t = np.asarray(spec["arctic_transform"]["translation"], dtype=np.float64).reshape(3)
            except (KeyError, TypeError, ValueError):
                raise CalibrationError(f"{where}: 'arctic_transform' needs a 3x3 'rotation' and a 3-vector 'translation'") from None
            if abs(np.linalg.det(A_R) - 1) > 1e-6 or np.abs(A_R @ A_R.T - np.eye(3)).max() > 1e-6:
                raise CalibrationError(f"{where}: 'arctic_transform.rotation' is not a rotation matrix")
            if np.abs(A_R @ d - [0, 0, -1]).max() > 1e-6 or np.abs(A_R @ p + A_t).max() > 1e-6:
                raise CalibrationError(f"{where}: 'arctic_transform' does not take the axis to the origin along -z")
        rest = spec.get("moving_rest", {})
        try:
            rest = {str(k): np.asarray(v, dtype=np.float64).reshape(3) for k, v in dict(rest).items()}
        except (TypeError, ValueError):
            raise CalibrationError(f"{where}: 'moving_rest' must map marker labels to 3 numbers (metres)") from None
        bad = sorted(k for k, v in rest.items() if not np.isfinite(v).all())
        if bad:
            raise CalibrationError(f"{where}: 'moving_rest' of markers {bad} is not finite")
        digest = spec.get("object_markers_digest") or ""
        try:
            known = {str(k): (str(v["part"]), np.asarray(v["position"], dtype=np.float64).reshape(3))
                     for k, v in dict(spec.get("object_markers") or {}).items()}
        except (KeyError, TypeError, ValueError):
            raise CalibrationError(f"{where}: 'object_markers' must map labels to {{\"part\", \"position\"}}") from None
        if not isinstance(digest, str):
            raise CalibrationError(f"{where}: 'object_markers_digest' must be a string, got {digest!r}")
        # the rest is report, not needed to solve: an edited or damaged value becomes NaN / empty, not a crash
        def number(key):
            v = spec.get(key)
            return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan")

        def table(key):
            v = spec.get(key)
            ok = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)
            return {str(k): float(x) for k, x in v.items() if ok(x)} if isinstance(v, dict) else {}

        its = spec.get("iterations")
        return cls(moving_rest=rest, axis_point=p, axis_direction=d, rms_mm=number("rms_mm"),
                   range_deg=number("range_deg"), angles=np.zeros(0),
                   marker_circle_rms_mm=table("marker_circle_rms_mm"), marker_rms_mm=table("marker_rms_mm"),
                   marker_radius_mm=table("marker_radius_mm"), frames_used=np.zeros(0, bool),
                   rest=str(spec.get("rest", "")), iterations=its if isinstance(its, int) else 0,
                   arctic_rotation=A_R, arctic_translation=A_t, object_markers=known, markers_digest=digest)


def axis_line(point, direction, *, where: str, names=("'axis' point", "direction"), unit: bool = False,
              error=CalibrationError) -> tuple[np.ndarray, np.ndarray]:
    """A rotation axis as given in a file -> (point (3,), unit direction (3,)), or `error` naming the file:
    3 finite numbers each, a direction that is not the zero vector (with unit, one of norm 1)."""
    try:
        p = np.asarray(point, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(f"{where}: {names[0]} and {names[1]} must be 3 finite numbers each") from None
    if p.shape != (3,) or d.shape != (3,) or not (np.isfinite(p).all() and np.isfinite(d).all()):
        raise error(f"{where}: {names[0]} and {names[1]} must be 3 finite numbers each")
    n = np.linalg.norm(d)
    if unit and abs(n - 1) > 1e-3:
        raise error(f"{where}: {names[1]} must be a unit vector, its norm is {n:.6g}")
    if n < 1e-9:
        raise error(f"{where}: {names[1]} is the zero vector")
    return p, d / n


def arctic_transform(axis_point, axis_direction):
    """Rigid transform A of the canonical frame with A(p) = 0 and A_R d = -z (the smallest such rotation).

    Returns A_R (3, 3), A_t (3,) with x_arctic = A_R x + A_t. For an axis already through the origin
    along -z (ARCTIC's own meshes) A is the identity.
    """
    d = np.asarray(axis_direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    p = np.asarray(axis_point, dtype=np.float64)
    p = p - (p @ d) * d                              # the axis point closest to the origin
    target = np.array([0.0, 0.0, -1.0])
    v = np.cross(d, target)
    s, c = np.linalg.norm(v), float(d @ target)
    if s < 1e-12:
        A_R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])  # pi about x when d = +z
    else:
        K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
        ang = np.arctan2(s, c)
        A_R = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * (K @ K)
    return A_R, -A_R @ p


def _check_not_collinear(points, what):
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 3:
        raise CalibrationError(f"{what}: {len(pts)} markers; at least 3 non-collinear markers are needed")
    s = np.linalg.svd(pts - pts.mean(0), compute_uv=False)
    if s[1] / np.sqrt(len(pts)) < MIN_SPREAD:
        raise CalibrationError(f"{what}: the markers are collinear; add a marker off their line")


def calibrate_axis(base_rest, base_positions, moving_rest, moving_positions, *, moving_labels=None,
                   rest_frame: int | None = None, min_range_deg: float = MIN_RANGE_DEG,
                   outlier_mm: float = 3.0, polish_passes: int = 1, max_rms_mm: float = MAX_RMS_MM,
                   where: str = "calibration capture") -> AxisCalibration:
    """Calibrate the rotation axis from a capture articulating the object.

    base_rest : (B, 3) canonical base marker positions, metres
    base_positions : (T, B, 3) world, metres, NaN where unseen
    moving_rest : (K, 3) canonical moving marker positions at articulation 0 (object.json), metres
    moving_positions : (T, K, 3) world, metres, NaN where unseen
    rest_frame : use the canonicalised moving markers of this row as rest positions instead
    polish_passes : times the frames are re-canonicalised by the joint 7-dof pose (all markers, the
        current axis) before refining the axis again; 0 keeps the base-only Kabsch canonicalisation
    max_rms_mm : a fit worse than this is an error naming the worst markers, never a calib.json
    Raises CalibrationError, saying what to do, for degenerate input (too little articulation, base
    markers unseen in most frames, moving markers on the axis, collinear markers).
    """
    base_rest = np.asarray(base_rest, dtype=np.float64)
    moving_rest = np.asarray(moving_rest, dtype=np.float64)
    base_positions = np.asarray(base_positions, dtype=np.float64)
    moving_positions = np.asarray(moving_positions, dtype=np.float64)
    T, K = moving_positions.shape[:2]
    labels = list(moving_labels) if moving_labels is not None else [f"moving_{i}" for i in range(K)]
    _check_not_collinear(base_rest, f"{where}: base part")
    _check_not_collinear(moving_rest, f"{where}: moving part")
    if T < 10:
        raise CalibrationError(f"{where}: only {T} frame{'' if T == 1 else 's'} (at least 10 are needed); record the "
                               f"object articulated through its range (a few seconds)")

    # 1. canonicalise by the base
    base = solve_rigid(base_rest, base_positions, outlier_mm=outlier_mm)   # drops spikes / swapped labels
    R, t = base.R, base.t
    base_positions = np.where(base.used[..., None], base_positions, np.nan)
    base_ok = base.valid
    if base_ok.mean() < MIN_BASE_FRACTION:
        seen = np.isfinite(base_positions).all(axis=2).sum(axis=1)
        raise CalibrationError(
            f"{where}: only {base_ok.sum()} of {T} frames see 3 or more non-collinear base markers "
            f"(median {int(np.median(seen))} seen); check the base marker labels or re-record with the base visible")
    canon = to_canonical(R, t, moving_positions)     # NaN where base invalid or marker unseen
    seen = np.isfinite(canon).all(axis=2)

    if rest_frame is not None:
        if not (0 <= rest_frame < T):
            raise CalibrationError(f"{where}: rest frame {rest_frame} is outside the capture (0..{T - 1})")
        if not seen[rest_frame].all():
            miss = [labels[i] for i in np.flatnonzero(~seen[rest_frame])]
            full = np.flatnonzero(seen.all(axis=1))   # frames that see the base and every moving marker
            hint = (f"the nearest frame that sees them all is {int(full[np.argmin(np.abs(full - rest_frame))])}"
                    if len(full) else "no frame sees them all; leave --rest-frame out to use object.json's positions")
            raise CalibrationError(f"{where}: rest frame {rest_frame} does not see moving markers {miss} (or the base); {hint}")
        moving_rest = canon[rest_frame].copy()
        rest_desc = f"frame {rest_frame}"
    else:
        rest_desc = "object.json"

    # 2. circles per moving marker
    centre_ref = np.concatenate([base_rest, moving_rest]).mean(axis=0)
    circles, good = {}, []
    spread = np.array([np.sqrt(np.nanmean(((canon[:, k] - np.nanmean(canon[:, k], 0)) ** 2).sum(1)))
                       if seen[:, k].sum() >= 3 else 0.0 for k in range(K)])
    if (seen.sum(axis=0) < 10).all():
        raise CalibrationError(
            f"{where}: the moving markers {labels} are seen (with the base) in fewer than 10 frames; "
            f"check their labels in the capture")
    if (spread < 0.001).all():
        raise CalibrationError(
            f"{where}: the moving markers do not move relative to the base (RMS < 1 mm): articulate the object "
            f"through its range during the calibration, and place moving markers away from the hinge")
    for k in range(K):
        if seen[:, k].sum() < 10 or spread[k] < 0.0005:
            continue
        c = fit_circle_3d(canon[seen[:, k], k], outlier=outlier_mm / 1000.0)
        circles[labels[k]] = c
        if c.radius >= ON_AXIS_RADIUS:
            good.append(k)
    if not good:
        raise CalibrationError(
            f"{where}: every moving marker lies on the rotation axis (circle radius < {ON_AXIS_RADIUS * 1000:.0f} mm); "
            f"place moving markers at least 2 cm from the hinge")
    on_axis = [labels[k] for k in range(K) if labels[k] in circles and k not in good]
    if on_axis:
        warnings.warn(f"{where}: moving markers {on_axis} lie within {ON_AXIS_RADIUS * 1000:.0f} mm of the axis; "
                      f"they do not constrain it")
    arcs = np.array([circles[labels[k]].arc for k in good])
    if np.degrees(arcs.max()) < min_range_deg:
        raise CalibrationError(
            f"{where}: the articulation spans only {np.degrees(arcs.max()):.1f} degrees (< {min_range_deg:g}); "
            f"open and close the object through its full range during the calibration capture")

    # 3. line through the centres (direction from the normals when the centres bunch together)
    normals = np.array([circles[labels[k]].normal for k in good])
    normals *= np.sign(normals @ normals[int(np.argmax(arcs))])[:, None]
    wts = np.array([circles[labels[k]].radius * circles[labels[k]].arc for k in good])
    n_mean = (wts[:, None] * normals).sum(0)
    n_mean /= np.linalg.norm(n_mean)
    centres = np.array([circles[labels[k]].centre for k in good])
    p0, d_line, along = fit_line(centres, wts)
    d0 = d_line * np.sign(d_line @ n_mean) if (len(good) >= 2 and along > 0.02) else n_mean
    if len(good) >= 2 and along > 0.02 and np.degrees(np.arccos(min(1.0, abs(d_line @ n_mean)))) > 10:
        d0 = n_mean  # centres disagree with the circle planes: trust the planes

    # 4. joint refinement (with one round of outlier rejection on the observations)
    use = seen.copy()
    use[:, [k for k in range(K) if k not in good]] = False
    fr, mk = np.nonzero(use)
    ref = refine_axis(moving_rest[mk], canon[fr, mk], fr, T, p0, d0, centre_ref)
    thr = max(outlier_mm / 1000.0, 5 * np.sqrt(np.mean(ref.residual**2)))
    bad = ref.residual > thr
    if bad.any() and (~bad).sum() > 10:
        keep = ~bad
        fr, mk = fr[keep], mk[keep]
        ref = refine_axis(moving_rest[mk], canon[fr, mk], fr, T, ref.axis_point, ref.axis_direction, centre_ref,
                          angles=ref.angles)
    # 5. re-canonicalise with the joint pose (base and moving markers, the axis just found) and refine
    # again: Kabsch on the base alone is noisy about the line of elongated base marker sets
    for _ in range(polish_passes):
        obs_m = np.full_like(moving_positions, np.nan)
        obs_m[fr, mk] = moving_positions[fr, mk]
        w0 = np.where(np.bincount(fr, minlength=T) > 0, ref.angles, np.nan)
        R, t, w0 = refine_pose(base_rest, base_positions, moving_rest, obs_m, R, t, w0, ref.axis_point,
                               ref.axis_direction, iterations=2)
        canon = to_canonical(R, t, moving_positions)
        ok = np.isfinite(canon[fr, mk]).all(axis=1)
        fr, mk = fr[ok], mk[ok]
        ref = refine_axis(moving_rest[mk], canon[fr, mk], fr, T, ref.axis_point, ref.axis_direction, centre_ref,
                          angles=np.where(np.isfinite(w0), w0, ref.angles))
    used = np.bincount(fr, minlength=T) > 0
    d, p = ref.axis_direction, ref.axis_point
    w = np.where(used, ref.angles, np.nan)
    w_unwrapped = np.full(T, np.nan)
    u = np.unwrap(w[used])
    u -= 2 * np.pi * np.round(np.median(u) / (2 * np.pi))  # the rest pose is 0: stay on its branch
    # sign of d: the calibration's articulation positive on average (opening positive). Counting signs
    # instead would let the noise of the many frames at rest decide when the rest frame is nearly closed.
    if u.mean() < 0:
        d, u = -d, -u
    w_unwrapped[used] = u
    # an articulation is a smooth motion; angles that jump frame to frame like white noise (median step
    # ~1.1 std) are the fit of noise: a static lid, or a base pose spinning about nearly collinear markers
    steps = np.abs(np.diff(u))[np.diff(np.flatnonzero(used)) == 1]
    if len(steps) >= 10 and np.median(steps) > 0.5 * np.std(u):
        raise CalibrationError(
            f"{where}: the fitted articulation jumps {np.degrees(np.median(steps)):.1f} degrees from frame to frame "
            f"(spread {np.degrees(np.std(u)):.1f}): noise, not motion; the moving part does not turn relative to the "
            f"base. Open and close the object through its full range during the calibration capture")
    rng = float(np.degrees(np.nanmax(w_unwrapped) - np.nanmin(w_unwrapped)))
    if rng < min_range_deg:
        raise CalibrationError(
            f"{where}: the articulation spans only {rng:.1f} degrees (< {min_range_deg:g}); "
            f"open and close the object through its full range during the calibration capture")
    p = closest_point_on_line(p, d, np.zeros(3))
    res = ref.residual
    marker_rms = {labels[k]: float(1000 * np.sqrt(np.mean(res[mk == k] ** 2))) for k in good if (mk == k).any()}
    rms_mm = float(1000 * np.sqrt(np.mean(res**2)))
    if not rms_mm <= max_rms_mm:
        worst = sorted(marker_rms, key=marker_rms.get, reverse=True)[:3]
        listing = ", ".join(f"{k} {marker_rms[k]:.1f} mm" for k in worst)
        raise CalibrationError(
            f"{where}: the markers do not move as a rigid base and a part turning about one axis: RMS "
            f"residual {rms_mm:.1f} mm (> {max_rms_mm:g}), worst {listing}; check object.json's labels and "
            f"positions of both parts against the capture's")
    return AxisCalibration(
        axis_point=p, axis_direction=d / np.linalg.norm(d),
        rms_mm=rms_mm, range_deg=rng, angles=w_unwrapped,
        marker_circle_rms_mm={k: 1000 * c.rms for k, c in circles.items()},
        marker_rms_mm=marker_rms,
        marker_radius_mm={k: 1000 * c.radius for k, c in circles.items()},
        frames_used=used, rest=rest_desc, iterations=ref.iterations,
        moving_rest={lab: moving_rest[k].copy() for k, lab in enumerate(labels)})


def calibrate_object(obj, positions, *, rest_frame: int | None = None, where: str = "calibration capture",
                     **options) -> AxisCalibration:
    """Calibrate `obj` (articap.solvers.objects.ArticulatedObject) from positions (T, M, 3) in obj.marker_labels order."""
    if obj.is_rigid:
        raise CalibrationError(f"{where}: object {obj.name} has only a base part; a rigid object needs no calibration")
    positions = np.asarray(positions, dtype=np.float64)
    b, m = obj.part_mask("base"), obj.part_mask("moving")
    cal = calibrate_axis(obj.marker_positions[b], positions[:, b], obj.marker_positions[m], positions[:, m],
                         moving_labels=obj.labels_of("moving"), rest_frame=rest_frame, where=where, **options)
    # remembered so that a later edit of object.json makes this calibration stale (stale_markers)
    known = {k: (part, np.array(pos)) for k, part, pos in zip(obj.marker_labels, obj.marker_parts, obj.marker_positions)}
    return replace(cal, object_markers=known,
                   markers_digest=object_markers_digest(obj.marker_labels, obj.marker_parts, obj.marker_positions))

"""Named body marker layouts on the open body, placed by anatomical landmark.

Three layouts, each {label: {"vertex": open-body vertex id, "offset": metres along the rest normal}}:

* ``plugin-gait``: the Vicon Plug-in Gait full body (39 markers, the 14 mm markers of a gait lab: centre
  9.5 mm from the skin, 7 mm radius on a 2.5 mm base);
* ``grab``: the 67-marker MoSh++ / GRAB set by name (articap.solvers.body_layout.SMPLX_GRAB's names; 9.5 mm,
  MoSh++'s distance_from_skin);
* ``daphnee``: the anatomical upper-body names of the real capture ../shared/data/c3d/Vicon.c3d (pelvis,
  thorax, right clavicle, scapula, arm, forearm and hand; 9.5 mm).

They are shipped as package data (solvers/data/body_layouts/<name>.json, articap's native layout format with
each marker's rule as "landmark"); `open_layout(name)` reads one. `build_layouts(model)` recomputes them
from the rules below on the open body's rest mesh (tests check that the shipped files are what the rules
give, so a change of rule or of the mesh shows).

How a marker is placed: every rule is a ray, from a point inside the body built from the rig's joints
(MPFB's joint cubes, as regressed by the open body) and fixed anatomical proportions, in a direction of the
body's frame (anterior -Y, left +X, up +Z; limb directions taken perpendicular to the bone), restricted to
the vertices of one or a few segments (a vertex's segment is its largest skinning weight) and, where the
other side could be hit, to one side. The marker's vertex is the one of those segments nearest to where the
ray last leaves the surface of their triangles (so within half an edge, 5-10 mm on the trunk, of the
landmark; stage I's latent offsets place the marker finer). Each rule's text
(LANDMARKS) says which ray, e.g. "LASI: anterior ray at ASIS height (hip joint + 0.30 PW + 11 mm) and half
the ASIS breadth (0.36 of the hip breadth) off the midline: the anterior superior iliac spine". PW is the
pelvis width (inter-ASIS distance) and the heights of the spine's vertebrae are interpolated between C7 and
PSIS (the thoracic and lumbar vertebrae are roughly evenly spread: T10 is halfway between C7 and S1).
Where a layout's name is ambiguous the choice is stated (GRAB's IWR / OWR: inner = medial = ulnar styloid).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from articap.capture.layout import MOSHPP_SKIN_DISTANCE
from articap.errors import LayoutError

from .body_layout import SMPLX_GRAB
from .lbs import LBSModel, vertex_normals

DATA = Path(__file__).resolve().parent / "data" / "body_layouts"
LAYOUT_NAMES = ("plugin-gait", "grab", "daphnee", "daphnee-vicon")
PIG_SKIN_DISTANCE = 0.0095  # metres: a 14 mm marker (7 mm radius) on a 2.5 mm base
RAY_RADIUS = 0.006          # metres: how near the ray a vertex must be to count as hit

_X, _Y, _Z = np.eye(3)
ANTERIOR, POSTERIOR, UP = -_Y, _Y, _Z


def _unit(d):
    d = np.asarray(d, float)
    return d / np.linalg.norm(d)


def _perp(d, axis):
    """d made perpendicular to axis, unit."""
    a = _unit(axis)
    return _unit(d - (d @ a) * a)


@dataclass(frozen=True, eq=False)
class Body:
    """What the rules read off a rest mesh: vertices, outward normals, joints, each vertex's segment."""

    v: np.ndarray
    n: np.ndarray
    joints: dict
    segment: np.ndarray
    names: tuple
    faces: np.ndarray

    @classmethod
    def of(cls, model: LBSModel) -> "Body":
        from .body_fit import joint_names

        names = joint_names(model)
        v = np.asarray(model.v_template, float)
        J = np.asarray(model.J_regressor) @ v
        return cls(v, vertex_normals(v, np.asarray(model.faces)), dict(zip(names, J)),
                   np.asarray(model.weights).argmax(1), names, np.asarray(model.faces))

    def j(self, name):
        if name not in self.joints:
            raise LayoutError(f"body landmarks: the model has no joint {name!r} (the rules need the open body's)")
        return self.joints[name]

    def region(self, *segments, side: int = 0):
        """Vertices whose largest skinning weight is one of `segments`; side +1 / -1: only x > 0 / x < 0."""
        ids = [self.names.index(s) for s in segments if s in self.names]
        mask = np.isin(self.segment, ids)
        if side:
            mask &= side * self.v[:, 0] > 0
        return mask

    def hit(self, origin, direction, mask) -> int:
        """The vertex of `mask` nearest to where the ray origin + t direction (t > 0) last leaves the surface
        made of the triangles with a vertex in `mask` (Moller-Trumbore on each); a ray that meets none of them
        takes the vertex farthest along it among those within RAY_RADIUS of it (a wider radius if none is)."""
        d = _unit(direction)
        o = np.asarray(origin, float)
        f = self.faces[mask[self.faces].any(1)]
        a, e1, e2 = self.v[f[:, 0]], self.v[f[:, 1]] - self.v[f[:, 0]], self.v[f[:, 2]] - self.v[f[:, 0]]
        h = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, h)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        sv = o - a
        u = inv * np.einsum("ij,ij->i", sv, h)
        q = np.cross(sv, e1)
        w = inv * (q @ d)
        t = inv * np.einsum("ij,ij->i", e2, q)
        ok &= (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0)
        ids = np.flatnonzero(mask)
        if ok.any():
            p = o + t[ok].max() * d
            return int(ids[np.argmin(np.linalg.norm(self.v[ids] - p, axis=1))])
        u = self.v[ids] - o
        along = u @ d
        perp = np.linalg.norm(u - along[:, None] * d, axis=1)
        r = RAY_RADIUS
        while True:
            ok = (along > 0) & (perp < r)
            if ok.any():
                return int(ids[ok][np.argmax(along[ok])])
            r *= 1.5
            if r > 0.2:
                raise LayoutError("body landmarks: a ray found no surface (the mesh is not the open body's)")

    # -- measurements the rules share ----------------------------------------------------------------
    @property
    def stature(self) -> float:
        return float(np.ptp(self.v[:, 2]))

    @property
    def hip_breadth(self) -> float:
        m = self.region("pelvis", "spine1", "left_hip", "right_hip")
        m &= np.abs(self.v[:, 2] - self.j("left_hip")[2]) < 0.05
        return float(np.ptp(self.v[m, 0]))

    @property
    def pw(self) -> float:
        """pelvis width (inter-ASIS distance), metres: 0.72 of the hip breadth (0.70-0.74 in adults)"""
        return 0.72 * self.hip_breadth

    def asis_z(self) -> float:
        """Harrington's hip joint centre is 0.30 PW + 10.9 mm below the ASIS: inverted"""
        return float(self.j("left_hip")[2] + 0.30 * self.pw + 0.0109)

    def psis_z(self) -> float:
        return self.asis_z() + 0.025   # the pelvis tilted ~10 degrees forward over its ~15 cm depth

    def c7(self) -> int:
        return self.hit(self.j("neck"), POSTERIOR, self.region("neck", "spine5", "spine4"))

    def vertebra_z(self, level: float) -> float:
        """height of the thoracic spinous process T<level> (0 = C7, 10 = T10, ~17 = S1 at the PSIS)"""
        z7, zs = self.v[self.c7(), 2], self.psis_z()
        return float(z7 + level / 17.0 * (zs - z7))

    def midline_back(self, z) -> int:
        return self.hit(np.array([0.0, -0.03, z]), POSTERIOR, self.region(*_TRUNK) & (np.abs(self.v[:, 0]) < 0.05))

    def midline_front(self, z) -> int:
        return self.hit(np.array([0.0, -0.03, z]), ANTERIOR, self.region(*_TRUNK) & (np.abs(self.v[:, 0]) < 0.05))

    def jugular_z(self) -> float:
        return float(0.5 * (self.j("left_collar")[2] + self.j("right_collar")[2]))

    def xiphoid_z(self) -> float:
        return self.jugular_z() - 0.105 * self.stature   # the sternum: ~17.5 cm at 1.665 m

    def ac(self, p) -> np.ndarray:
        """acromioclavicular joint: 60 % of the way from the scapula joint to the shoulder (glenohumeral) joint"""
        return self.j(f"{p}_scapula") + 0.6 * (self.j(f"{p}_shoulder") - self.j(f"{p}_scapula"))

    def radial(self, p) -> np.ndarray:
        """unit direction from the little finger's side of the wrist to the thumb's, across the forearm"""
        return _perp(self.j(f"{p}_index1") - self.j(f"{p}_pinky1"), self.j(f"{p}_wrist") - self.j(f"{p}_elbow"))

    def dorsal(self, p, s) -> np.ndarray:
        """unit normal of the back of the hand (hand axis x radial direction, its sign by side)"""
        a = self.j(f"{p}_middle1") - self.j(f"{p}_wrist")
        return _unit(s * np.cross(self.radial(p), a))


_TRUNK = ("pelvis", "spine1", "spine2", "spine3", "spine4", "spine5", "neck", "left_collar", "right_collar",
          "left_scapula", "right_scapula")
_SIDES = (("L", "left", +1), ("R", "right", -1))


def _along(b, p, a, c, t):
    return b.j(f"{p}_{a}") + t * (b.j(f"{p}_{c}") - b.j(f"{p}_{a}"))


def _limb(b, p, s, a, c, t, direction, segs, *, side=True):
    """ray from the bone a -> c at fraction t, `direction` made perpendicular to the bone"""
    axis = b.j(f"{p}_{c}") - b.j(f"{p}_{a}")
    return b.hit(_along(b, p, a, c, t), _perp(direction, axis), b.region(*[f"{p}_{g}" for g in segs],
                                                                           side=s if side else 0))


def _head(b, s, depth, front: bool, spread=0.55):
    """ray from the head's axis at `depth` (fraction of the way from the top of the head to the neck joint)"""
    m = b.region("head")
    top = b.v[m, 2].max()
    z = top - depth * (top - b.j("neck")[2])
    sl = m & (np.abs(b.v[:, 2] - z) < 0.01)
    o = np.array([0.0, 0.5 * (b.v[sl, 1].min() + b.v[sl, 1].max()), z])
    return b.hit(o, _unit(s * spread * _X + (ANTERIOR if front else POSTERIOR)), m)


def _foot(b, p):
    """(vertex ids of the foot below the ankle, heel y, toe y) of one side"""
    m = b.region(f"{p}_ankle") & (b.v[:, 2] < b.j(f"{p}_ankle")[2])
    y = b.v[m, 1]
    return m, y.max(), y.min()


def _foot_slab(b, p, frac):
    m, heel, toe = _foot(b, p)
    y = heel + frac * (toe - heel)
    sl = m & (np.abs(b.v[:, 1] - y) < 0.01)
    return m, np.array([b.v[sl, 0].mean(), y, b.v[sl, 2].min() + 0.005]), b.v[sl, 2]


def _toe(b, p):
    m, o, _ = _foot_slab(b, p, 0.73)
    return b.hit(o, UP, m)


def _scap(b, p, s, frac_x, level):
    """back ray at `frac_x` of the shoulder joint's distance from the midline, at vertebra `level`'s height"""
    x = s * frac_x * abs(b.j(f"{p}_shoulder")[0])
    return b.hit(np.array([x, -0.03, b.vertebra_z(level)]), POSTERIOR,
                 b.region(*_TRUNK, f"{p}_shoulder", side=s))


def _asis(b, s, front=True):
    x = s * (0.5 if front else 0.23) * b.pw
    z = b.asis_z() if front else b.psis_z()
    return b.hit(np.array([x, b.j("left_hip")[1], z]), ANTERIOR if front else POSTERIOR,
                 b.region("pelvis", "spine1", "spine2", "left_hip", "right_hip", side=s))


def _rules() -> dict:
    """{layout: {label: (landmark text, rule(Body) -> vertex id)}}"""
    pig, grab, daph = {}, {}, {}
    for P, p, s in _SIDES:
        lat = s * _X
        pig[f"{P}FHD"] = ("front head: over the temple, ray 45 deg lateral of anterior from the head's axis at 40 % of "
                          "the way from the top of the head to the neck joint",
                          lambda b, s=s: _head(b, s, 0.40, True, spread=1.0))
        pig[f"{P}BHD"] = ("back head: ray 25 deg lateral of posterior in the front head markers' plane",
                          lambda b, s=s: _head(b, s, 0.40, False, spread=0.47))
        pig[f"{P}SHO"] = ("shoulder: over the acromioclavicular joint (60 % from the scapula joint to the shoulder "
                          "joint), upward ray", lambda b, p=p, s=s: b.hit(b.ac(p), UP, b.region(
                              *_TRUNK, f"{p}_shoulder", side=s)))
        t_upa = 0.45 if s > 0 else 0.6   # Plug-in Gait places UPA and FRM asymmetrically
        pig[f"{P}UPA"] = (f"upper arm: lateral ray at {t_upa:.0%} of the way shoulder -> elbow (asymmetric)",
                          lambda b, p=p, s=s, t=t_upa, d=lat: _limb(b, p, s, "shoulder", "elbow", t, d, ["shoulder"]))
        pig[f"{P}ELB"] = ("elbow: lateral epicondyle, ray from the elbow joint lateral, perpendicular to the humerus",
                          lambda b, p=p, s=s, d=lat: _limb(b, p, s, "shoulder", "elbow", 1.0, d, ["shoulder", "elbow"]))
        t_frm = 0.5 if s > 0 else 0.65
        pig[f"{P}FRM"] = (f"forearm: lateral ray at {t_frm:.0%} of the way elbow -> wrist (asymmetric)",
                          lambda b, p=p, s=s, t=t_frm, d=lat: _limb(b, p, s, "elbow", "wrist", t, d, ["elbow"]))
        pig[f"{P}WRA"] = ("wrist A: radial styloid, ray from the wrist joint to the thumb's side across the forearm",
                          lambda b, p=p, s=s: b.hit(b.j(f"{p}_wrist"), b.radial(p),
                                                    b.region(f"{p}_wrist", f"{p}_elbow")))
        pig[f"{P}WRB"] = ("wrist B: ulnar styloid, ray from the wrist joint to the little finger's side",
                          lambda b, p=p, s=s: b.hit(b.j(f"{p}_wrist"), -b.radial(p),
                                                    b.region(f"{p}_wrist", f"{p}_elbow")))
        pig[f"{P}FIN"] = ("finger: dorsum of the hand just proximal to the second metacarpal head (90 % of the way "
                          "wrist -> index MCP), dorsal ray",
                          lambda b, p=p, s=s: b.hit(_along(b, p, "wrist", "index1", 0.9), b.dorsal(p, s),
                                                    b.region(f"{p}_wrist", f"{p}_index1")))
        pig[f"{P}ASI"] = ("anterior superior iliac spine: anterior ray at ASIS height (hip joint + 0.30 PW + 11 mm, "
                          "Harrington's regression inverted) and PW / 2 off the midline (PW = 0.72 hip breadth)",
                          lambda b, s=s: _asis(b, s, True))
        pig[f"{P}PSI"] = ("posterior superior iliac spine: posterior ray 25 mm above the ASIS height, 0.23 PW off "
                          "the midline", lambda b, s=s: _asis(b, s, False))
        pig[f"{P}THI"] = ("thigh: lateral ray at the lower third of the thigh (2/3 of the way hip -> knee)",
                          lambda b, p=p, s=s, d=lat: _limb(b, p, s, "hip", "knee", 2 / 3, d, ["hip"]))
        pig[f"{P}KNE"] = ("knee: lateral femoral epicondyle, ray from the knee joint lateral, perpendicular to the "
                          "femur", lambda b, p=p, s=s, d=lat: _limb(b, p, s, "hip", "knee", 1.0, d, ["hip", "knee"]))
        pig[f"{P}TIB"] = ("tibia: lateral ray at the lower third of the shank (2/3 of the way knee -> ankle)",
                          lambda b, p=p, s=s, d=lat: _limb(b, p, s, "knee", "ankle", 2 / 3, d, ["knee"]))
        pig[f"{P}ANK"] = ("ankle: lateral malleolus, ray from the ankle joint lateral, perpendicular to the shank",
                          lambda b, p=p, s=s, d=lat: _limb(b, p, s, "knee", "ankle", 1.0, d, ["knee", "ankle"]))
        pig[f"{P}TOE"] = ("toe: over the second metatarsal head, upward ray at 73 % of the foot's length from the heel",
                          lambda b, p=p: _toe(b, p))
        pig[f"{P}HEE"] = ("heel: calcaneus, posterior ray at the toe marker's height",
                          lambda b, p=p: b.hit(np.array([b.j(f"{p}_ankle")[0], b.j(f"{p}_ankle")[1],
                                                         b.v[_toe(b, p), 2]]), POSTERIOR, _foot(b, p)[0]))
    pig["C7"] = ("seventh cervical vertebra: posterior ray from the neck joint (the base of the neck)",
                 lambda b: b.c7())
    pig["T10"] = ("tenth thoracic vertebra: posterior midline at 10/17 of the way C7 -> PSIS height",
                  lambda b: b.midline_back(b.vertebra_z(10)))
    pig["CLAV"] = ("jugular notch: anterior midline ray at the sternoclavicular (collar) joints' height",
                   lambda b: b.midline_front(b.jugular_z()))
    pig["STRN"] = ("xiphoid process: anterior midline ray 0.105 stature (17.5 cm) below the jugular notch",
                   lambda b: b.midline_front(b.xiphoid_z()))
    pig["RBAK"] = ("right back: middle of the right scapula (55 % of the shoulder joint's distance off the "
                   "midline, at T5), posterior ray", lambda b: _scap(b, "right", -1, 0.55, 5))
    pig = dict(sorted(pig.items()))

    # GRAB / MoSh++: the names it shares with Plug-in Gait are the same landmarks
    same = {"C7": "C7", "CLAV": "CLAV", "STRN": "STRN"}
    for P, p, s in _SIDES:
        for k in ("FHD", "BHD", "SHO", "ELB", "FIN", "THI", "KNE", "TIB", "ANK", "TOE", "HEE"):
            same[f"{P}{k}"] = f"{P}{k}"
        same[f"{P}FWT"], same[f"{P}BWT"] = f"{P}ASI", f"{P}PSI"
        same[f"{P}OWR"], same[f"{P}IWR"] = f"{P}WRA", f"{P}WRB"
    for g, q in same.items():
        if g not in SMPLX_GRAB:
            continue
        text, rule = pig[q]
        grab[g] = (text if g == q else f"as Plug-in Gait's {q}: {text}", rule)
    for P, p, s in _SIDES:
        lat = s * _X
        grab[f"{P}BAK"] = ("back: middle of the scapula (55 % of the shoulder joint's distance off the midline, at "
                           "T5), posterior ray", lambda b, p=p, s=s: _scap(b, p, s, 0.55, 5))
        grab[f"{P}BCEP"] = ("biceps: anterior ray at 50 % of the way shoulder -> elbow",
                            lambda b, p=p, s=s: _limb(b, p, s, "shoulder", "elbow", 0.5, ANTERIOR, ["shoulder"]))
        grab[f"{P}BSH"] = ("back of the shoulder: posterior deltoid, posterior ray from the shoulder joint",
                           lambda b, p=p, s=s: b.hit(b.j(f"{p}_shoulder"), POSTERIOR,
                                                     b.region(f"{p}_shoulder", "spine5", "spine4", side=s)))
        grab[f"{P}BUM"] = ("buttock: posterior ray 6 cm below the hip joint, 70 % of its distance off the midline",
                           lambda b, p=p, s=s: b.hit(b.j(f"{p}_hip") * [0.7, 1, 1] - [0, 0, 0.06], POSTERIOR,
                                                     b.region("pelvis", "spine1", f"{p}_hip", side=s)))
        grab[f"{P}CHEECK"] = ("cheek: ray 40 deg lateral of anterior from the head's axis at 60 % of the way top of "
                              "the head -> neck joint", lambda b, s=s: _head(b, s, 0.60, True, spread=0.8))
        grab[f"{P}ELBIN"] = ("inner elbow: medial epicondyle, ray from the elbow joint medial, perpendicular to the "
                             "humerus", lambda b, p=p, s=s, d=-lat: _limb(b, p, s, "shoulder", "elbow", 1.0, d,
                                                                         ["shoulder", "elbow"], side=False))
        grab[f"{P}FRM2"] = ("forearm: dorsal ray at 40 % of the way elbow -> wrist",
                            lambda b, p=p, s=s: _limb(b, p, s, "elbow", "wrist", 0.4, b.dorsal(p, s), ["elbow"],
                                                      side=False))
        grab[f"{P}FTHI"] = ("front thigh: anterior ray at 50 % of the way hip -> knee",
                            lambda b, p=p, s=s: _limb(b, p, s, "hip", "knee", 0.5, ANTERIOR, ["hip"]))
        grab[f"{P}FTHIIN"] = ("front inner thigh: anteromedial ray (45 deg) at 60 % of the way hip -> knee",
                              lambda b, p=p, s=s, d=-lat: _limb(b, p, s, "hip", "knee", 0.6, _unit(ANTERIOR + d),
                                                                ["hip"]))
        grab[f"{P}KNI"] = ("inner knee: medial femoral epicondyle, ray from the knee joint medial",
                           lambda b, p=p, s=s, d=-lat: _limb(b, p, s, "hip", "knee", 1.0, d, ["hip", "knee"]))
        grab[f"{P}MT1"] = ("first metatarsal head: medial ray at 73 % of the foot's length, a third of the way up",
                           lambda b, p=p, s=s: _mt(b, p, -s))
        grab[f"{P}MT5"] = ("fifth metatarsal head: lateral ray at 65 % of the foot's length, a third of the way up",
                           lambda b, p=p, s=s: _mt(b, p, s, 0.65))
        grab[f"{P}NWST"] = ("natural waist: anterolateral ray (45 deg) from the midline at navel height (30 % of "
                            "the way ASIS -> xiphoid)", lambda b, s=s: b.hit(
                                np.array([0, -0.03, _navel_z(b)]), _unit(s * _X + ANTERIOR),
                                b.region(*_TRUNK, side=s)))
        grab[f"{P}RSTBEEF"] = ("foot (the SSM set's third foot marker; its name gives no landmark): lateral "
                               "midfoot over the base of the fifth metatarsal, lateral ray at 45 % of the foot's "
                               "length", lambda b, p=p, s=s: _mt(b, p, s, 0.45))
        grab[f"{P}THMB"] = ("thumb: dorsal-radial ray from the middle of the thumb's proximal phalanx",
                            lambda b, p=p, s=s: b.hit(_along(b, p, "thumb2", "thumb3", 0.5),
                                                      _unit(b.dorsal(p, s) + b.radial(p)),
                                                      b.region(f"{p}_thumb2", f"{p}_thumb3")))
    grab["LBUST"] = ("left bust: anterior ray 9 cm left of the midline, halfway jugular notch -> xiphoid",
                     lambda b: b.hit(np.array([0.09, -0.03, 0.5 * (b.jugular_z() + b.xiphoid_z())]), ANTERIOR,
                                     b.region(*_TRUNK, side=1)))
    grab["RBUSTLO"] = ("right bust, low: anterior ray 9 cm right of the midline at the xiphoid's height",
                       lambda b: b.hit(np.array([-0.09, -0.03, b.xiphoid_z()]), ANTERIOR, b.region(*_TRUNK, side=-1)))
    grab["RFRM2IN"] = ("inner right forearm: volar ray at 40 % of the way elbow -> wrist",
                       lambda b: _limb(b, "right", -1, "elbow", "wrist", 0.4, -b.dorsal("right", -1), ["elbow"],
                                       side=False))
    grab["MBLLY"] = ("mid belly: anterior midline at navel height (30 % of the way ASIS -> xiphoid)",
                     lambda b: b.midline_front(_navel_z(b)))
    grab["T8"] = ("eighth thoracic vertebra: posterior midline at 8/17 of the way C7 -> PSIS height",
                  lambda b: b.midline_back(b.vertebra_z(8)))
    grab = {k: grab[k] for k in sorted(grab) if k in SMPLX_GRAB}

    # the Vicon.c3d subject (right side only): the shoulder-complex names of ISB-style protocols
    p, s = "right", -1
    rad, dor = (lambda b: b.radial(p)), (lambda b: b.dorsal(p, s))
    arm = lambda b: b.region(f"{p}_shoulder", side=s)
    fore = lambda b: b.region(f"{p}_elbow", f"{p}_wrist")
    clav = lambda b, t: b.j(f"{p}_collar") + t * (b.ac(p) - b.j(f"{p}_collar"))
    shoulder = lambda b: b.region(*_TRUNK, f"{p}_shoulder", side=s)
    daph.update({
        "ASISr": pig["RASI"], "ASISl": pig["LASI"], "PSISr": pig["RPSI"], "PSISl": pig["LPSI"],
        "STER": ("sternum, jugular notch (Plug-in Gait's CLAV)", pig["CLAV"][1]),
        "STERr": ("sternum, right of the notch: anterior ray 15 mm right of the midline, 15 mm above the jugular "
                  "notch's height", lambda b: b.hit(np.array([-0.015, -0.03, b.jugular_z() + 0.015]), ANTERIOR,
                                                     b.region(*_TRUNK))),
        "STERl": ("sternum, left of the notch: as STERr, mirrored", lambda b: b.hit(
            np.array([0.015, -0.03, b.jugular_z() + 0.015]), ANTERIOR, b.region(*_TRUNK))),
        "XIPH": ("xiphoid process (Plug-in Gait's STRN)", pig["STRN"][1]),
        "T1": ("first thoracic vertebra: posterior midline at 1/17 of the way C7 -> PSIS height",
               lambda b: b.midline_back(b.vertebra_z(1))),
        "T10": pig["T10"],
        "CLAV_SC": ("sternoclavicular joint: anterosuperior ray (45 deg) from the right collar joint",
                    lambda b: b.hit(b.j(f"{p}_collar"), _unit(ANTERIOR + UP), shoulder(b))),
        "CLAVm": ("clavicle, middle: anterosuperior ray at 50 % of the way SC joint -> AC joint",
                  lambda b: b.hit(clav(b, 0.5), _unit(ANTERIOR + UP), shoulder(b))),
        "CLAV_ant": ("clavicle, anterior face at 60 % of the way SC -> AC: ray 27 deg up from anterior",
                     lambda b: b.hit(clav(b, 0.6), _unit(ANTERIOR + 0.5 * UP), shoulder(b))),
        "CLAV_post": ("clavicle, superior-posterior edge at 60 % of the way SC -> AC: ray 11 deg posterior of up",
                      lambda b: b.hit(clav(b, 0.6), _unit(UP + 0.2 * POSTERIOR), shoulder(b))),
        "CLAVl": ("clavicle, lateral: anterosuperior ray at 80 % of the way SC -> AC",
                  lambda b: b.hit(clav(b, 0.8), _unit(ANTERIOR + UP), shoulder(b))),
        "CLAV_AC": ("acromioclavicular joint (Plug-in Gait's RSHO)", pig["RSHO"][1]),
        "ACRO_tip": ("acromion, lateral tip: ray from the shoulder joint, lateral and 60 deg up",
                     lambda b: b.hit(b.j(f"{p}_shoulder"), _unit(0.6 * s * _X + UP), shoulder(b))),
        "SCAP_AA": ("acromial angle (posterolateral corner of the acromion): ray from the shoulder joint, up, "
                    "lateral and posterior", lambda b: b.hit(b.j(f"{p}_shoulder"), _unit(0.6 * s * _X + UP + 0.8 * _Y),
                                                             shoulder(b))),
        "SCAPl": ("spine of the scapula, lateral: posterior ray at 70 % of the shoulder joint's distance off the "
                  "midline, at T2", lambda b: _scap(b, p, s, 0.70, 2)),
        "SCAPm": ("spine of the scapula, medial: posterior ray at 55 %, at T2.5", lambda b: _scap(b, p, s, 0.55, 2.5)),
        "SCAP_RS": ("root of the scapular spine: posterior ray at 42 % of the shoulder joint's distance off the "
                    "midline, at T3", lambda b: _scap(b, p, s, 0.42, 3)),
        "SCAP_SA": ("superior angle of the scapula: posterior ray at 42 %, at T1",
                    lambda b: _scap(b, p, s, 0.42, 1)),
        "SCAP_IA": ("inferior angle of the scapula: posterior ray at 50 %, at T7",
                    lambda b: _scap(b, p, s, 0.50, 7)),
        "SCAP_CP": ("coracoid process: anterior ray 35 mm medial of the shoulder joint, at its height",
                    lambda b: b.hit(b.j(f"{p}_shoulder") + [0.035, 0, 0], ANTERIOR, shoulder(b))),
        "DELT": ("deltoid tuberosity: lateral ray at 45 % of the way shoulder -> elbow",
                 lambda b: _limb(b, p, s, "shoulder", "elbow", 0.45, s * _X, ["shoulder"])),
        "ARMl": ("arm, lateral: lateral ray at 60 % of the way shoulder -> elbow",
                 lambda b: _limb(b, p, s, "shoulder", "elbow", 0.6, s * _X, ["shoulder"])),
        "ARMm": ("arm, medial: medial ray at 60 % of the way shoulder -> elbow",
                 lambda b: b.hit(_along(b, p, "shoulder", "elbow", 0.6), _perp(-s * _X, b.j(f"{p}_elbow") -
                                                                                 b.j(f"{p}_shoulder")), arm(b))),
        "ARMp_up": ("arm, posterior, upper: posterior ray at 40 % of the way shoulder -> elbow",
                    lambda b: _limb(b, p, s, "shoulder", "elbow", 0.4, POSTERIOR, ["shoulder"])),
        "ARMp_do": ("arm, posterior, lower: posterior ray at 70 % of the way shoulder -> elbow",
                    lambda b: _limb(b, p, s, "shoulder", "elbow", 0.7, POSTERIOR, ["shoulder"])),
        "EPICl": ("lateral epicondyle (Plug-in Gait's RELB)", pig["RELB"][1]),
        "EPICm": ("medial epicondyle (GRAB's RELBIN)", grab["RELBIN"][1]),
        "LARM_elb": ("forearm by the elbow (olecranon, ulna): dorsal-ulnar ray at 15 % of the way elbow -> wrist",
                     lambda b: b.hit(_along(b, p, "elbow", "wrist", 0.15), _unit(dor(b) - rad(b)), fore(b))),
        "LARMl": ("forearm, lateral (radial) side: radial ray at 50 % of the way elbow -> wrist",
                  lambda b: b.hit(_along(b, p, "elbow", "wrist", 0.5), rad(b), fore(b))),
        "LARMm": ("forearm, medial (ulnar) side: ulnar ray at 50 % of the way elbow -> wrist",
                  lambda b: b.hit(_along(b, p, "elbow", "wrist", 0.5), -rad(b), fore(b))),
        "LARM_ant": ("forearm, anterior (volar): volar ray at 60 % of the way elbow -> wrist",
                     lambda b: b.hit(_along(b, p, "elbow", "wrist", 0.6), -dor(b), fore(b))),
        "STYLr": ("radial styloid (Plug-in Gait's RWRA)", pig["RWRA"][1]),
        "STYLr_up": ("radius, 12 % of the forearm proximal of the styloid: radial ray",
                     lambda b: b.hit(_along(b, p, "elbow", "wrist", 0.88), rad(b), fore(b))),
        "STYLu": ("ulnar styloid (Plug-in Gait's RWRB)", pig["RWRB"][1]),
        "WRIST": ("dorsal wrist: dorsal ray from the wrist joint", lambda b: b.hit(b.j(f"{p}_wrist"), dor(b), fore(b))),
        "INDEX": ("second metacarpal head: dorsal ray from the index MCP joint",
                  lambda b: b.hit(b.j(f"{p}_index1"), dor(b), b.region(f"{p}_wrist", f"{p}_index1"))),
        "LASTC": ("fifth metacarpal head: dorsal-ulnar ray from the little finger's MCP joint",
                  lambda b: b.hit(b.j(f"{p}_pinky1"), _unit(dor(b) - 0.5 * rad(b)),
                                  b.region(f"{p}_wrist", f"{p}_pinky1"))),
        "LATH": ("hand, lateral (radial): dorsal-radial ray halfway wrist -> index MCP",
                 lambda b: b.hit(_along(b, p, "wrist", "index1", 0.5), _unit(dor(b) + rad(b)),
                                 b.region(f"{p}_wrist"))),
        "MEDH": ("hand, medial (ulnar): dorsal-ulnar ray halfway wrist -> little finger MCP",
                 lambda b: b.hit(_along(b, p, "wrist", "pinky1", 0.5), _unit(dor(b) - rad(b)),
                                 b.region(f"{p}_wrist"))),
    })
    return {"plugin-gait": pig, "grab": grab, "daphnee": daph}


def _navel_z(b):
    return b.asis_z() + 0.3 * (b.xiphoid_z() - b.asis_z())


def _mt(b, p, direction_sign, frac=0.73):
    m, o, zs = _foot_slab(b, p, frac)
    o = o.copy()
    o[2] = zs.min() + (zs.max() - zs.min()) / 3
    return b.hit(o, direction_sign * _X, m)


LANDMARKS = {name: {lab: text for lab, (text, _) in rules.items()} for name, rules in _rules().items()}
_OFFSETS = {"plugin-gait": PIG_SKIN_DISTANCE, "grab": MOSHPP_SKIN_DISTANCE, "daphnee": MOSHPP_SKIN_DISTANCE}


def build_layouts(model: LBSModel) -> dict:
    """{layout name: {label: {"vertex", "offset"}}} by the rules, on `model`'s rest mesh (the open body's
    joint names are needed)."""
    b = Body.of(model)
    return {name: {lab: {"vertex": rule(b), "offset": _OFFSETS[name]} for lab, (_, rule) in rules.items()}
            for name, rules in _rules().items()}


def layout_json(name: str, layout: dict) -> dict:
    """The shipped file's content: articap's native layout (capture.layout.layout_from_dict reads it)."""
    return {"name": name, "surface_model": "open-body",
            "about": "articap.solvers.body_landmarks: each marker placed by its landmark rule on the open body",
            "markers": {lab: {"entity": "body", "vertex": int(m["vertex"]), "offset": float(m["offset"]),
                              "landmark": LANDMARKS.get(name, {}).get(lab, m.get("landmark", ""))}
                        for lab, m in layout.items()}}


@lru_cache(maxsize=8)
def _read(name: str) -> dict:
    from articap.capture.layout import layout_from_dict

    path = DATA / f"{name}.json"
    try:
        spec = json.loads(path.read_text())
    except FileNotFoundError:
        raise LayoutError(f"{path}: the shipped layout {name!r} is missing from this articap build") from None
    lay = layout_from_dict(spec, source=str(path))
    return {e.label: {"vertex": int(e.vertex), "offset": float(e.offset)} for e in lay.entries}


def open_layout(name: str) -> dict:
    """A shipped layout on the open body: {label: {"vertex", "offset"}} (a fresh copy)."""
    key = str(name).strip().lower()
    if key not in LAYOUT_NAMES:
        raise LayoutError(f"body layout {name!r}: the open body's shipped layouts are {', '.join(LAYOUT_NAMES)}")
    return {k: dict(v) for k, v in _read(key).items()}


def write_layouts(folder: Path = DATA, *, extra: dict | None = None) -> list[Path]:
    """Write the rules' layouts on the open body (and `extra` {name: layout json dict}) as <name>.json, each
    through a temporary file and a rename (a reader never sees half a file). Run `python -m
    articap.solvers.body_landmarks` after changing a rule or the open body."""
    import os

    from .open_body import open_body

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    specs = {name: layout_json(name, lay) for name, lay in build_layouts(open_body()).items()}
    specs.update(extra or {})
    out = []
    for name, spec in specs.items():
        path = folder / f"{name}.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(spec, indent=1) + "\n")
        os.replace(tmp, path)
        out.append(path)
    _read.cache_clear()
    return out


if __name__ == "__main__":
    for p in write_layouts():
        print(p)

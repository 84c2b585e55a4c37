"""The open hand: a procedural right and left hand that articap builds itself (no download, no licence).

Same arrays as MANO (`LBSModel`), in MANO's rest frame and joint order, so MANO poses drive it alike:

* right hand, flat, metres: fingers point along -x, the back of the hand faces +y, the thumb lies on +z
  (palmar of the palm plane), the wrist joint near MANO's (0.0957, 0.0064, 0.0062). Positive rotation
  about +z flexes a finger toward the palm, as with MANO.
* joints: 0 wrist; 1-3 index; 4-6 middle; 7-9 pinky; 10-12 ring; 13-15 thumb (CMC, MCP, IP), recovered
  from the vertices by `J_regressor` (the centroid of a vertex ring round each joint), so shape moves
  them; `tip_vertices` are the fingertip ends in the order thumb, index, middle, ring, pinky.
* mesh: a closed rounded palm and one closed tube per digit with rings packed round each joint, the
  tubes overlapping the palm (six watertight shells; no boolean union). 806 vertices, 1588 faces.
* skinning weights: smooth blends across each joint (smoothstep over +-7 mm at the MCP/CMC, +-5.5 mm at
  PIP/MCP, +-4.5 mm at DIP/IP); the palm round each knuckle and over the thenar follows its digit.
* shape: 10 linear components, coefficient 1 = about one standard deviation of adult variation,
  see SHAPE_COMPONENTS. Linearised by a central difference of the procedural generator at +-0.5.
* pose correctives are zero (a procedural hand has no learnt correctives); pose_mean is zero (flat)
  unless flat_hand_mean=False, which adds RELAXED_POSE: articap's own relaxed hand (not MANO's
  licensed hands_mean; fitted to ARCTIC grasps, see below), so poses stored relative to a mean hand
  (ARCTIC's, fitted with flat_hand_mean=False) drive the open hand as they drove MANO.

Proportions (mean shape): hand length (wrist joint to middle fingertip) 189 mm, breadth across the
metacarpal heads 85 mm; phalanx lengths after adult anthropometry (middle finger 43 / 27 / 23 mm from joint centre to joint centre and tip).
The left hand is the mirror image (x -> -x) with faces flipped, as MANO's left hand is.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from .lbs import LBSModel

WRIST = np.array([0.0957, 0.0064, 0.0062])  # MANO's right wrist joint at rest, metres

# (name, meaning) of each shape coefficient, in order; coefficient 1 is about one standard deviation.
SHAPE_COMPONENTS = (
    ("size", "uniform scale about the wrist, 5 % per unit (hand length sd ~9 mm)"),
    ("palm_width", "breadth of palm and spacing of the knuckles, 5 % per unit (~4 mm)"),
    ("finger_length", "length of the four fingers, 5 % per unit"),
    ("thickness", "palm thickness and digit radii, 7 % per unit"),
    ("thumb_length", "length of the thumb, 6 % per unit"),
    ("palm_length", "wrist-to-knuckle length, 4 % per unit (~3.5 mm)"),
    ("index_ring_ratio", "index longer and ring shorter, 3 % per unit each"),
    ("little_length", "length of the little finger, 6 % per unit"),
    ("finger_girth", "digit radii only, 7 % per unit"),
    ("wrist_width", "width of the wrist end of the palm, 6 % per unit"),
)
N_SHAPE = len(SHAPE_COMPONENTS)

_RING = 10  # vertices per digit ring
_PALM_RING = 16  # vertices per palm ring (even: the ring centroid is its centre)

# digits: MANO joint ids, first joint in hand coordinates (u distal, w radial, h dorsal; metres,
# relative to the wrist), per-segment direction (degrees toward radial, degrees toward dorsal),
# segment lengths (joint 1 -> joint 2 -> joint 3 -> tip) and half-widths at joint 1, 2, 3 and the tip.
_DIGITS = {
    "thumb": dict(joints=(13, 14, 15), base=(0.024, 0.022, -0.013), dirs=((48, 0), (34, -12), (36, -8)),
                  lengths=(0.041, 0.031, 0.029), radii=(0.0155, 0.0114, 0.0106, 0.0088), depth=0.85,
                  roll=60.0),
    "index": dict(joints=(1, 2, 3), base=(0.092, 0.022, 0.0), dirs=((4, 0),) * 3,
                  lengths=(0.039, 0.023, 0.021), radii=(0.0105, 0.0100, 0.0086, 0.0076), depth=0.88, roll=0.0),
    "middle": dict(joints=(4, 5, 6), base=(0.095, 0.0, 0.0005), dirs=((-1, 0),) * 3,
                   lengths=(0.043, 0.027, 0.023), radii=(0.0108, 0.0103, 0.0089, 0.0079), depth=0.88, roll=0.0),
    "ring": dict(joints=(10, 11, 12), base=(0.090, -0.019, 0.0), dirs=((-7, 0),) * 3,
                 lengths=(0.040, 0.026, 0.022), radii=(0.0102, 0.0097, 0.0084, 0.0074), depth=0.88, roll=0.0),
    "pinky": dict(joints=(7, 8, 9), base=(0.082, -0.036, -0.002), dirs=((-14, 0),) * 3,
                  lengths=(0.031, 0.019, 0.020), radii=(0.0092, 0.0086, 0.0074, 0.0066), depth=0.88, roll=0.0),
}
_DIGIT_ORDER = ("thumb", "index", "middle", "ring", "pinky")  # also the fingertip order
# blend half-widths at joint 1, 2, 3 (metres)
_BLEND = (0.007, 0.0055, 0.0045)

# palm: rings along u with half-width A, half-thickness B; poles close both ends
_PALM_U = np.array([-0.012, 0.000, 0.020, 0.043, 0.064, 0.081, 0.092, 0.098, 0.1015])
_PALM_A = np.array([0.022, 0.0275, 0.034, 0.040, 0.042, 0.0425, 0.041, 0.036, 0.025])
_PALM_B = np.array([0.014, 0.0175, 0.017, 0.0155, 0.0145, 0.0135, 0.0125, 0.010, 0.006])
_PALM_POLES = (-0.016, 0.103)
_PALM_WRIST_RING = 1  # the ring whose centroid is the wrist joint
PALM_VERTICES = slice(0, len(_PALM_U) * _PALM_RING + 2)  # the palm shell comes first, then the digits
_PALM_EXP = 0.6  # superellipse exponent of the palm section (rounded rectangle)
_PALM_ARC = 7.5  # 1/m: the distal edge curves back toward the sides (knuckle arc)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _spow(x, e):
    return np.sign(x) * np.abs(x) ** e


def _to_mano(p):
    """hand coordinates (u distal, w radial, h dorsal) relative to the wrist -> MANO right frame."""
    p = np.asarray(p, dtype=np.float64)
    return np.stack([-p[..., 0], p[..., 2], p[..., 1]], axis=-1)


def _dir(radial_deg, dorsal_deg):
    a, b = np.radians(radial_deg), np.radians(dorsal_deg)
    return np.array([np.cos(a) * np.cos(b), np.sin(a) * np.cos(b), np.sin(b)])


def _digit_rings(name, c):
    """Ring centres, axes, half-widths, arclength s and segment of one digit for shape factors c."""
    d = _DIGITS[name]
    length_scale = {"thumb": c["thumb_length"], "index": c["finger_length"] * c["index"],
                    "middle": c["finger_length"], "ring": c["finger_length"] * c["ring"],
                    "pinky": c["finger_length"] * c["pinky"]}[name]
    base = np.array(d["base"], dtype=np.float64)
    base = base * np.array([c["palm_length"], c["palm_width"], c["thickness"]])
    dirs = [_dir(*a) for a in d["dirs"]]
    lengths = np.array(d["lengths"]) * length_scale
    girth = c["girth"] * c["thickness"]
    radii = np.array(d["radii"]) * girth
    joints = [base]
    for seg in range(3):
        joints.append(joints[-1] + dirs[seg] * lengths[seg])
    s_joint = np.concatenate([[0.0], np.cumsum(lengths)])
    cap = 0.9 * radii[3]
    # (segment, offset from the segment's start joint, at a joint?)
    stations = [(0, -0.016, False), (0, -0.006, False), (0, 0.0, True), (0, 0.006, False),
                (1, -0.005, False), (1, 0.0, True), (1, 0.005, False),
                (2, -0.004, False), (2, 0.0, True), (2, 0.004, False)]
    centres, axes, half, s_list = [], [], [], []
    for seg, off, at_joint in stations:
        if at_joint and seg > 0:
            axis = dirs[seg - 1] + dirs[seg]
        else:
            axis = dirs[seg] if off >= 0 or seg == 0 else dirs[seg - 1]
        centres.append(joints[seg] + (dirs[seg] if off >= 0 or seg == 0 else dirs[seg - 1]) * off)
        axes.append(axis / np.linalg.norm(axis))
        s = s_joint[seg] + off
        s_list.append(s)
        r = np.interp(s, s_joint, radii) if s >= 0 else radii[0] * (0.8 if off < -0.01 else 1.0)
        half.append(r)
    # fingertip cap: a quarter ellipse from the last full ring to the tip pole
    for gamma in (0.0, 35.0, 65.0):
        g = np.radians(gamma)
        s = s_joint[3] - cap * (1.0 - np.sin(g))
        centres.append(joints[2] + dirs[2] * (s - s_joint[2]))
        axes.append(dirs[2])
        s_list.append(s)
        half.append(radii[3] * np.cos(g))
    tip = joints[3]
    root = joints[0] - dirs[0] * 0.020
    return dict(centres=np.array(centres), axes=np.array(axes), half=np.array(half), s=np.array(s_list),
                tip=tip, root=root, joints=np.array(joints), s_joint=s_joint, dirs=dirs,
                depth=d["depth"], roll=d["roll"])


def _ring_frame(axis, roll_deg):
    """Width and height directions of a ring about a digit axis (height = back of the digit)."""
    up = np.array([0.0, 0.0, 1.0])  # dorsal in hand coordinates
    e_h = up - axis * (axis @ up)
    e_h /= np.linalg.norm(e_h)
    e_w = np.cross(e_h, axis)  # radial side for a right hand
    r = np.radians(roll_deg)  # the thumb nail faces radially: roll the section about the axis
    return np.cos(r) * e_w - np.sin(r) * e_h, np.sin(r) * e_w + np.cos(r) * e_h


def _factors(beta):
    """Shape coefficients (10,) -> multiplicative factors of the generator."""
    b = np.zeros(N_SHAPE)
    b[: len(beta)] = beta
    return dict(size=1 + 0.05 * b[0], palm_width=1 + 0.05 * b[1], finger_length=1 + 0.05 * b[2],
                thickness=1 + 0.07 * b[3], thumb_length=1 + 0.06 * b[4], palm_length=1 + 0.04 * b[5],
                index=1 + 0.03 * b[6], ring=1 - 0.03 * b[6], pinky=1 + 0.06 * b[7], girth=1 + 0.07 * b[8],
                wrist=1 + 0.06 * b[9])


def _palm_vertices(c):
    u = _PALM_U * c["palm_length"]
    taper = np.interp(u, [0.0, 0.04], [c["wrist"], 1.0])  # the wrist width factor fades out distally
    A = _PALM_A * c["palm_width"] * taper
    B = _PALM_B * c["thickness"]
    w_c = np.interp(u, [0.0, 0.09], [0.0, -0.007 * c["palm_width"]])
    h_c = np.interp(u, [0.0, 0.06], [0.0, -0.001 * c["thickness"]])
    om = 2 * np.pi * np.arange(_PALM_RING) / _PALM_RING
    w = w_c[:, None] + A[:, None] * _spow(np.cos(om), _PALM_EXP)
    h = h_c[:, None] + B[:, None] * _spow(np.sin(om), _PALM_EXP)
    ramp = _smoothstep((u - 0.03 * c["palm_length"]) / (0.04 * c["palm_length"]))
    uu = u[:, None] - _PALM_ARC / c["palm_width"] * (w - w_c[:, None]) ** 2 * ramp[:, None]
    rings = np.stack([uu, w, h], axis=-1).reshape(-1, 3)
    poles = np.array([[_PALM_POLES[0] * c["palm_length"], 0.0, 0.0],
                      [_PALM_POLES[1] * c["palm_length"], w_c[-1], h_c[-1]]])
    return np.concatenate([rings, poles])


def _digit_vertices(name, c):
    r = _digit_rings(name, c)
    om = 2 * np.pi * np.arange(_RING) / _RING
    out = []
    for centre, axis, a in zip(r["centres"], r["axes"], r["half"]):
        e_w, e_h = _ring_frame(axis, r["roll"])
        out.append(centre + a * np.cos(om)[:, None] * e_w + a * r["depth"] * np.sin(om)[:, None] * e_h)
    out.append([r["root"], r["tip"]])
    return np.concatenate(out), r


def _build(beta) -> np.ndarray:
    """Vertices (V, 3) of the right hand in MANO's frame for shape coefficients beta (any length <= 10)."""
    c = _factors(np.asarray(beta, dtype=np.float64))
    parts = [_palm_vertices(c)] + [_digit_vertices(n, c)[0] for n in _DIGIT_ORDER]
    v = np.concatenate(parts) * c["size"]
    v = _to_mano(v)
    wrist = v[_PALM_WRIST_RING * _PALM_RING:(_PALM_WRIST_RING + 1) * _PALM_RING].mean(axis=0)
    return v - wrist + WRIST  # the wrist joint stays at MANO's for every shape


def _tube_faces(n_rings, n_around, start):
    """Faces of a closed tube: rings start.. (n_rings * n_around), then the first and last pole."""
    f = []
    first_pole = start + n_rings * n_around
    last_pole = first_pole + 1
    for r in range(n_rings - 1):
        for k in range(n_around):
            a = start + r * n_around + k
            b = start + r * n_around + (k + 1) % n_around
            f += [[a, b, b + n_around], [a, b + n_around, a + n_around]]
    for k in range(n_around):
        a, b = start + k, start + (k + 1) % n_around
        f.append([first_pole, b, a])
        a, b = start + (n_rings - 1) * n_around + k, start + (n_rings - 1) * n_around + (k + 1) % n_around
        f.append([a, b, last_pole])
    return np.array(f, dtype=np.int64)


@lru_cache(maxsize=1)
def _right_hand() -> LBSModel:
    c0 = _factors(np.zeros(N_SHAPE))
    verts = _build(np.zeros(N_SHAPE))
    n_palm = len(_PALM_U) * _PALM_RING + 2
    faces = [_tube_faces(len(_PALM_U), _PALM_RING, 0)]
    J = 16
    weights = np.zeros((len(verts), J))
    J_reg = np.zeros((J, len(verts)))
    J_reg[0, _PALM_WRIST_RING * _PALM_RING:(_PALM_WRIST_RING + 1) * _PALM_RING] = 1.0 / _PALM_RING
    tips = []
    start = n_palm
    palm_hand = _palm_vertices(c0)  # hand coordinates of the palm (mean shape) for its weights
    for name in _DIGIT_ORDER:
        v_d, r = _digit_vertices(name, c0)
        n_rings = len(r["centres"])
        faces.append(_tube_faces(n_rings, _RING, start))
        j1, j2, j3 = _DIGITS[name]["joints"]
        # arclength of every digit vertex: its ring's s, the poles at the ends
        s = np.concatenate([np.repeat(r["s"], _RING), [-0.020, r["s_joint"][3]]])
        steps = [_smoothstep((s - r["s_joint"][k] + _BLEND[k]) / (2 * _BLEND[k])) for k in range(3)]
        weights[start:start + len(s), 0] = 1 - steps[0]
        weights[start:start + len(s), j1] = steps[0] - steps[1]
        weights[start:start + len(s), j2] = steps[1] - steps[2]
        weights[start:start + len(s), j3] = steps[2]
        for k, j in enumerate((j1, j2, j3)):
            ring = (2, 5, 8)[k]
            J_reg[j, start + ring * _RING:start + (ring + 1) * _RING] = 1.0 / _RING
        tips.append(start + n_rings * _RING + 1)
        # the palm round this digit's first joint follows it
        rel = palm_hand - r["joints"][0]
        d0 = r["dirs"][0]
        along = rel @ d0
        if name == "thumb":
            seg = np.clip(along, 0.0, r["s_joint"][1])
            dist = np.linalg.norm(rel - seg[:, None] * d0, axis=1)
            w = 0.5 * _smoothstep((0.030 - dist) / 0.018) * _smoothstep((along + 0.016) / 0.020)
        else:
            lateral = np.abs(rel[:, 1] - along * d0[1])
            w = 0.6 * _smoothstep((along + 0.016) / 0.024) * _smoothstep((0.014 - lateral) / 0.009)
        weights[:n_palm, j1] = w
        start += len(s)
    palm_w = weights[:n_palm, 1:]
    total = palm_w.sum(axis=1)
    over = total > 1.0
    palm_w[over] /= total[over, None]
    weights[:n_palm, 1:] = palm_w
    weights[:n_palm, 0] = 1.0 - palm_w.sum(axis=1)
    faces = np.concatenate(faces)
    # central difference of the generator: linear shape blend shapes in metres per unit coefficient
    shapedirs = np.zeros(verts.shape + (N_SHAPE,))
    for k in range(N_SHAPE):
        e = np.zeros(N_SHAPE)
        e[k] = 0.5
        shapedirs[:, :, k] = (_build(e) - _build(-e)) / 1.0
    return _frozen(LBSModel(v_template=verts, shapedirs=shapedirs, posedirs=np.zeros((len(verts), 3, 9 * (J - 1))),
                            J_regressor=J_reg, weights=weights,
                            parents=np.array([-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]),
                            faces=faces, tip_vertices=np.array(tips), pose_mean=np.zeros(3 * J), name="open",
                            side="right"))


def _frozen(model: LBSModel) -> LBSModel:
    """The cached models are shared: make their arrays read-only so no caller edits them in place."""
    for value in vars(model).values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return model


# a relaxed hand (radians, 48 numbers, right hand): an anatomical guess (finger flexion about +z growing
# toward the pinky) with the thumb (7 numbers) and finger flexions (12, kept >= 0 and pulled toward the
# guess) fitted so that ARCTIC's s1 grasps (box_use_01, laptop_use_01), posed on the open hand, touch the
# real objects with the fingertips; tests/test_open_hand.py checks the thumb and index tips on the
# held-out box_grab_01 too.
RELAXED_POSE = np.zeros(48)
for _j, _z in zip(range(1, 13), (0.49, 0.61, 0.25, 0.55, 0.70, 0.30, 0.86, 0.73, 0.35, 0.74, 0.77, 0.31)):
    RELAXED_POSE[3 * _j + 2] = _z
RELAXED_POSE[39:48] = (0.99, -0.33, -0.45, -0.03, -0.03, 0.77, 0.0, 0.0, 0.25)
RELAXED_POSE.setflags(write=False)


def mirror_hand(model: LBSModel, side: str) -> LBSModel:
    """The mirror image x -> -x of a hand model (faces flipped so they still face outward)."""
    flip = np.array([-1.0, 1.0, 1.0])
    # pose correctives are driven by (R - I); the mirrored rotation is M R M, M = diag(flip)
    feature_sign = np.tile(np.outer(flip, flip).ravel(), model.n_joints - 1)
    return LBSModel(v_template=model.v_template * flip, shapedirs=model.shapedirs * flip[None, :, None],
                    posedirs=model.posedirs * flip[None, :, None] * feature_sign, J_regressor=model.J_regressor,
                    weights=model.weights, parents=model.parents, faces=model.faces[:, ::-1].copy(),
                    tip_vertices=model.tip_vertices, pose_mean=model.pose_mean * np.tile([1.0, -1.0, -1.0], model.n_joints),
                    name=model.name, side=side)


def open_hand(side: str = "right", *, flat_hand_mean: bool = True) -> LBSModel:
    """The procedural open hand for side "right" or "left" (see the module docstring).

    flat_hand_mean=False sets pose_mean to RELAXED_POSE (mirrored for the left hand)."""
    from dataclasses import replace

    from articap.errors import ModelError

    if side not in ("right", "left"):
        raise ModelError(f"open hand: side must be 'right' or 'left', got {side!r}")
    model = _right_hand() if side == "right" else _left_hand()
    if flat_hand_mean:
        return model
    mean = RELAXED_POSE if side == "right" else RELAXED_POSE * np.tile([1.0, -1.0, -1.0], 16)
    return _frozen(replace(model, pose_mean=np.array(mean)))


@lru_cache(maxsize=1)
def _left_hand() -> LBSModel:
    return _frozen(mirror_hand(_right_hand(), "left"))

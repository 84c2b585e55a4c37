"""A whole body that reaches for and holds what simulated hands hold: the body's pose per frame from the
hands' motion, by inverse kinematics of its arms and fingers (the truth of a body-and-hands capture).

The hands (MANO-convention models, MANO joint order, sim.hands / sim.interaction) lead; the body follows:
* it sits facing the hands, its left side toward the left hand, its shoulders behind and above where the
  hands work (SEAT, LEAN, BEHIND, ABOVE); the trunk, neck, head and legs sway a little (a reach-and-hold
  motion of small amplitude, SWAY; the collars and scapulae, which body markers barely see, stay) and the
  pelvis drifts after the hands; where a hand would be out of reach the pelvis moves toward it;
* each hand is placed first (`_place_hand`): the body's wrist, fifteen finger joints and five fingertips
  as near the MANO hand's 21 joints as the body's own proportions allow, in least squares (what the body
  fit's coupling to hands.npz minimises, articap.solvers.body_fit): a rigid fit of the whole hand
  alternating with a Gauss-Newton fit of each digit's bones (held near each bone aimed at the MANO hand's
  next joint, so that no digit flips between frames), each bone turned about its length as the MANO bone is. Two hand models never agree exactly (the open body's MakeHuman digit bases sit ~1 cm from
  MANO's, the thumb's more), so the wrists agree to the palms' best compromise, 5-8 mm;
  `matching_hand_shape` gives the MANO-convention hand the body's own proportions (one person);
* each arm by two-bone IK: the wrist joint exactly where the hand was placed, the elbow pointing down and
  out, the forearm's twist shared between the elbow and the wrist joints.

Works on a body whose joints are named as the open body's (articap.solvers.open_body: <side>_collar,
_scapula, _shoulder, _elbow, _wrist, _index1.., _thumb3) with 10 tip vertices. Metres, radians, frames
first; the only randomness is the Generator passed in.
"""
from __future__ import annotations

import numpy as np

from articap.errors import ModelError
from articap.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle

__all__ = ["hand_frames", "reach_motion", "matching_hand_shape"]

SIDES = ("left", "right")
FINGERS = ("index", "middle", "pinky", "ring", "thumb")   # MANO's order of joints 1..15
TIPS = ("thumb", "index", "middle", "ring", "pinky")      # MANO's joints 16..20, the body's tip order
#: radians: the sway of the joints the hands do not drive (one standard deviation per axis per key pose)
SWAY = {"spine": 0.04, "neck": 0.10, "head": 0.12, "hip": 0.05, "knee": 0.06,
        "ankle": 0.08}
SEAT = {"hip": -np.pi / 2, "knee": np.pi / 2}   # radians about the body's left axis: seated, shanks down
LEAN = 0.06          # radians of forward lean per spine joint (five: ~17 degrees in all)
BEHIND, ABOVE = 0.55, 0.30   # the shoulders' midpoint behind / above the hands' mean, in arm lengths
REACH = 0.95         # a hand farther from its shoulder than this share of the arm's length moves the pelvis
FOLLOW = 0.25        # share of the hands' drift the pelvis follows


def hand_frames(model, pose, shape, trans) -> dict:
    """What the body's IK needs of one MANO-convention hand: {"joints" (T, 21, 3) metres (tips appended),
    "rotations" (T, 16, 3, 3) world rotations of its joints, "rest" (16, 3) its shaped rest joints}.
    pose (T, 48) axis-angle relative to the model's pose_mean; shape (S,); trans (T, 3) metres."""
    from articap.solvers.lbs import forward, shaped_rest

    out = forward(model, np.asarray(pose, float), shape, np.asarray(trans, float), vertex_ids=[])
    return {"joints": out.joints, "rotations": out.transforms[:, :, :3, :3], "rest": shaped_rest(model, shape)[1][0]}


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rotz(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _frame(u, h):
    """(..., 3, 3) orthonormal columns [u, h', u x h'] with h' = h made perpendicular to the unit u."""
    h = _unit(h - np.sum(h * u, axis=-1, keepdims=True) * u)
    return np.stack([u, h, np.cross(u, h)], axis=-1)


def _min_rotation(a, b):
    """(..., 3, 3) the smallest rotation taking unit vectors a to b (a half turn about a perpendicular when
    they are opposite)."""
    v, c = np.cross(a, b), np.sum(a * b, axis=-1)
    s = np.linalg.norm(v, axis=-1)
    angle = np.arctan2(s, c)
    ortho = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0]))
    axis = np.where((s > 1e-12)[..., None], v / np.maximum(s, 1e-300)[..., None], _unit(ortho))
    return axis_angle_to_matrix(axis * angle[..., None])


def _twist_angle(R, axis):
    """(...,) radians: the twist of rotations R (..., 3, 3) about the unit `axis` (3,) (swing-twist split)."""
    rv = matrix_to_axis_angle(R)
    angle = np.linalg.norm(rv, axis=-1)
    half_s = np.sin(angle / 2)[..., None] * _unit(np.where(angle[..., None] > 1e-12, rv, axis))
    return 2 * np.arctan2(half_s @ axis, np.cos(angle / 2))


def _smooth(x, rate, seconds):
    """x (T, ...) low-passed by a Gaussian of `seconds` standard deviation (edges held)."""
    sig = max(seconds * rate, 1e-9)
    k = np.arange(-int(3 * sig) - 1, int(3 * sig) + 2)
    w = np.exp(-0.5 * (k / sig) ** 2)
    w /= w.sum()
    pad = np.concatenate([np.repeat(x[:1], len(k) // 2, 0), x, np.repeat(x[-1:], len(k) // 2, 0)])
    return np.stack([np.convolve(pad[:, i], w, mode="valid") for i in range(pad.shape[1])], axis=1) \
        if x.ndim == 2 else np.convolve(pad, w, mode="valid")


def _held(x):
    """x (T, ...) with non-finite frames replaced by the nearest finite one before (or the first after)."""
    ok = np.isfinite(x.reshape(len(x), -1)).all(1)
    if ok.all():
        return x
    if not ok.any():
        raise ModelError("reach: a hand has no finite frame to follow")
    idx = np.maximum.accumulate(np.where(ok, np.arange(len(x)), -1))
    idx[idx < 0] = np.flatnonzero(ok)[0]
    return x[idx]


class _Ids:
    """The open-body joints the IK drives, by name."""

    def __init__(self, model):
        from articap.solvers.body_fit import joint_names

        names = {n: j for j, n in enumerate(joint_names(model))}
        want = [f"{s}_{p}" for s in SIDES for p in ("collar", "scapula", "shoulder", "elbow", "wrist")]
        want += [f"{s}_{f}{k}" for s in SIDES for f in FINGERS for k in (1, 2, 3)]
        missing = [n for n in want if n not in names]
        if missing or len(model.tip_vertices) != 10:
            raise ModelError(f"reach: body {model.name} lacks the open body's arm and finger joints "
                             f"({', '.join(missing[:3]) or '10 tip vertices'})")
        self.names = names
        self.arm = {s: [names[f"{s}_{p}"] for p in ("shoulder", "elbow", "wrist")] for s in SIDES}
        self.fingers = {s: [[names[f"{s}_{f}{k}"] for k in (1, 2, 3)] for f in FINGERS] for s in SIDES}
        self.driven = sorted({j for s in SIDES for j in self.arm[s] + sum(self.fingers[s], [])})

    def of(self, part: str) -> list[int]:
        return [j for n, j in self.names.items() if n.split("_")[-1].rstrip("0123456789") == part
                or n.rstrip("0123456789") == part]


def _sway(model, ids: _Ids, T, rate, rng):
    """(T, J, 3, 3) local rotations of the joints the hands do not drive: seated, leaning, swaying."""
    from .bodies import reach_hold_motion

    amp = np.zeros(model.n_joints)
    for part, a in SWAY.items():
        amp[ids.of(part)] = a
    pose, _ = reach_hold_motion(model, T, rate, rng, amplitude=amp, still=ids.driven, wander=0.0, turn=0.15,
                                reach_s=(1.0, 2.0), hold_s=(0.5, 1.5))
    R = axis_angle_to_matrix(pose.reshape(T, -1, 3))
    base = np.tile(np.eye(3), (model.n_joints, 1, 1))
    left = np.array([1.0, 0.0, 0.0])   # the body's left axis at rest
    for part, angle in SEAT.items():
        base[ids.of(part)] = axis_angle_to_matrix(left * angle)
    base[ids.of("spine")] = axis_angle_to_matrix(left * LEAN)
    return base @ R


PALM = (0, 1, 4, 7, 10, 13)   # MANO joints: wrist, index1, middle1, pinky1, ring1, thumb1 (the rigid palm)
PLACE_ROUNDS = 6


def _fit_finger(base, bones, R_bones, targets, iterations: int = 8, stiffness: float = 0.01,
                damping: float = 1e-6):
    """One digit's bones turned (Gauss-Newton over the world rotation of each) so that its three joints past
    the base (the tip last) come nearest `targets` (T, 3, 3) metres in least squares, each turn away from the
    start costing `stiffness` metres per radian: two hands' digits of other proportions can meet the targets
    about as well bent one way or the other, and the start (each bone aimed at its MANO joint, continuous in
    time) keeps every frame on the same side (at 2 mm per radian a pinky flipped by 18 degrees in a frame).
    base (T, 3); bones [(3,)] rest vectors; R_bones [(T, 3, 3)] the start; damping : m^2, holds each bone's
    turn about its own length (which moves no joint)
    -> (R_bones, joints (T, 3, 3))."""
    from articap.geometry.rotations import skew

    T = len(base)
    R = np.stack(R_bones, axis=1)                                    # (T, 3, 3, 3)
    turned = np.zeros((T, 9))                                        # the turns so far (summed steps)
    reg = (stiffness ** 2 + damping) * np.eye(9)
    for it in range(iterations + 1):
        vec = np.einsum("tkab,kb->tka", R, np.asarray(bones))        # world bone vectors
        pts = base[:, None] + np.cumsum(vec, axis=1)
        if it == iterations:
            break
        Jac = np.zeros((T, 3, 3, 3, 3))                              # d joint_i / d turn_k, k <= i
        for k in range(3):
            Jac[:, k:, :, k] = -skew(vec[:, k])[:, None]
        Jac = Jac.reshape(T, 9, 9)
        r = (pts - targets).reshape(T, 9)
        rhs = np.swapaxes(Jac, 1, 2) @ r[..., None] + stiffness ** 2 * turned[..., None]
        step = np.linalg.solve(np.swapaxes(Jac, 1, 2) @ Jac + reg, -rhs)[..., 0]
        turned += step
        R = axis_angle_to_matrix(step.reshape(T, 3, 3)) @ R
    return list(np.swapaxes(R, 0, 1)), pts


def _place_hand(ids: _Ids, side: str, J_rest, tips_rest, Jm, Rm, mano_rest, rounds: int = PLACE_ROUNDS):
    """The body's `side` hand placed on a MANO hand: the pose nearest (least squares over the 21 joints, MANO
    order with the tips: what the body fit's coupling to hands.npz minimises) that keeps the body's own
    proportions. Alternates a rigid fit of the whole hand (Kabsch, fingers held) with each finger bone aimed
    at the MANO hand's next joint (its tip for the last bone), turned about its length as the MANO bone is.

    J_rest (J, 3) the body's shaped rest joints; tips_rest (10, 3) its shaped rest tip vertices (rigid with
    their last bones); Jm (T, 21, 3), Rm (T, 16, 3, 3) the MANO hand's joints and world rotations;
    mano_rest (16, 3) its shaped rest joints
    returns the wrist's world rotation (T, 3, 3) and joint (T, 3), {finger joint: (T, 3, 3) local rotation}
    """
    from articap.geometry.kabsch import fit_rigid

    wr = ids.arm[side][2]
    chains = ids.fingers[side]
    palm_b = [wr] + [c[0] for c in chains]
    # the rest palms' alignment, MANO's onto the body's: a MANO bone's turn seen in the body's rest frame
    A = fit_rigid(np.asarray(mano_rest, float)[list(PALM)], J_rest[palm_b][None])[0][0]
    tip_of = {f: tips_rest[5 * SIDES.index(side) + TIPS.index(f)] for f in FINGERS}
    R_w, t = fit_rigid(J_rest[palm_b], Jm[:, list(PALM)])   # the palm alone to start
    p = J_rest[wr] @ np.swapaxes(R_w, -1, -2) + t
    for r in range(rounds + 1):   # fingers, then the whole hand rigidly, ...; fingers last
        points, local = [p], {}
        for f, chain_ids in enumerate(chains):
            m = [1 + 3 * f, 2 + 3 * f, 3 + 3 * f, 16 + TIPS.index(FINGERS[f])]
            ends = [J_rest[chain_ids[1]], J_rest[chain_ids[2]], tip_of[FINGERS[f]]]
            bones = [e - J_rest[j] for e, j in zip(ends, chain_ids)]
            base = p + (J_rest[chain_ids[0]] - J_rest[wr]) @ np.swapaxes(R_w, -1, -2)
            R_bones, at = [], base
            for k, bone in enumerate(bones):   # aimed at the next MANO joint, turned as the MANO bone
                R0 = Rm[:, m[k]] @ A.T
                R_bones.append(_min_rotation(_unit(R0 @ bone), _unit(Jm[:, m[k + 1]] - at)) @ R0)
                at = at + R_bones[-1] @ bone
            R_bones, chain_pts = _fit_finger(base, bones, R_bones, Jm[:, m[1:]])
            R_parent = R_w
            for j, R_j in zip(chain_ids, R_bones):
                local[j] = np.swapaxes(R_parent, -1, -2) @ R_j
                R_parent = R_j
            points += [base] + list(np.swapaxes(chain_pts, 0, 1))
        # points in MANO order: wrist, per finger its three joints, then the tips (the last of each chain)
        body = np.stack(points, axis=1)                                     # (T, 1 + 5 * 4, 3)
        order = [0] + [1 + 4 * f + k for f in range(5) for k in range(3)] + \
            [1 + 4 * FINGERS.index(f) + 3 for f in TIPS]
        if r == rounds:
            break
        body = body[:, order]
        in_hand = (body - p[:, None]) @ R_w + J_rest[wr]                   # the hand's own (rest) frame
        R_w, t = fit_rigid(in_hand, Jm)
        p = J_rest[wr] @ np.swapaxes(R_w, -1, -2) + t
    return R_w, p, local


def reach_motion(model, shape, hands: dict, rate: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict]:
    """The body's motion following two hands (module docstring).

    model : the body (LBSModel named as the open body); shape : (S,) its shape coefficients
    hands : {"left", "right": hand_frames(...)} of MANO-convention hands over the same T frames
    returns pose (T, 3 J) axis-angle relative to the model's pose_mean (the root's orientation first), trans
      (T, 3) metres, and {"wrist_error" (T, 2) metres: the body's wrist joints from the hands' (left, right;
      the two palms' best agreement, not zero: the hands' proportions differ), "unreached" (T,) bool: a hand
      stayed out of reach (the arm stretched toward it)}
    """
    from articap.solvers.kinematics import chain
    from articap.solvers.lbs import shaped_rest

    if set(hands) != set(SIDES):
        raise ModelError(f"reach: both hands are needed, got {sorted(hands)}")
    ids = _Ids(model)
    parents = np.asarray(model.parents)
    v_rest, J_rest = (a[0] for a in shaped_rest(model, shape))
    Jm = {s: _held(np.asarray(hands[s]["joints"], float)) for s in SIDES}
    Rm = {s: _held(np.asarray(hands[s]["rotations"], float)) for s in SIDES}
    T = len(Jm["left"])
    if T < 2 or len(Jm["right"]) != T:
        raise ModelError(f"reach: the hands need the same number (>= 2) of frames, got {T} and {len(Jm['right'])}")
    # the body's hands placed where they agree best with the MANO hands' joints (_place_hand): the arms
    # then bring the body's wrist joints there
    placed = {s: _place_hand(ids, s, J_rest, v_rest[model.tip_vertices], Jm[s], Rm[s], hands[s]["rest"])
              for s in SIDES}
    wrist = {s: placed[s][1] for s in SIDES}

    # where the body sits: facing the hands, left side toward the left hand, shoulders behind and above
    lr = np.nanmean(wrist["left"] - wrist["right"], axis=0) * [1, 1, 0]
    yaw = np.arctan2(lr[1], lr[0]) if np.linalg.norm(lr) > 1e-3 else 0.0
    Rz = _rotz(yaw)
    facing, up = Rz @ [0.0, -1.0, 0.0], np.array([0.0, 0.0, 1.0])
    arm = {s: (np.linalg.norm(J_rest[ids.arm[s][1]] - J_rest[ids.arm[s][0]]),
               np.linalg.norm(J_rest[ids.arm[s][2]] - J_rest[ids.arm[s][1]])) for s in SIDES}
    L = float(np.mean([a + b for a, b in arm.values()]))
    local = _sway(model, ids, T, rate, rng)
    local[:, 0] = Rz @ local[:, 0]
    centre = 0.5 * (wrist["left"] + wrist["right"])
    trans = np.zeros((T, 3))
    Rg, o = chain(parents, J_rest, local, trans)
    shoulders = 0.5 * (o[:, ids.arm["left"][0]] + o[:, ids.arm["right"][0]])
    goal = centre.mean(0) - BEHIND * L * facing + ABOVE * L * up
    trans += goal - shoulders.mean(0) + FOLLOW * _smooth(centre - centre.mean(0), rate, 0.3)

    # the pelvis moves toward a hand out of reach (a few passes: the trunk's sway changes the shoulders)
    for _ in range(8):
        Rg, o = chain(parents, J_rest, local, trans)
        push = np.zeros((T, 3))
        for s in SIDES:
            d = wrist[s] - o[:, ids.arm[s][0]]
            dist = np.linalg.norm(d, axis=-1)
            push += np.maximum(dist - REACH * sum(arm[s]), 0.0)[:, None] * d / dist[:, None]
        if not push.any():
            break
        trans += _smooth(1.5 * push, rate, 0.05)   # smooth: the pelvis does not jump

    # the arms: two-bone IK, elbows down and out
    unreached = np.zeros(T, bool)
    for s in SIDES:
        sh, el, wr = ids.arm[s]
        a, b = arm[s]
        S, P = o[:, sh], wrist[s]
        side_axis = (Rz @ [1.0, 0.0, 0.0]) * (1.0 if s == "left" else -1.0)
        pole = _unit(-1.0 * up + 0.6 * side_axis - 0.4 * facing)
        d = P - S
        dist = np.linalg.norm(d, axis=-1)
        n = d / dist[:, None]
        far = (dist > a + b - 1e-6) | (dist < abs(a - b) + 1e-6)
        unreached |= far
        dist = np.clip(dist, abs(a - b) + 1e-6, a + b - 1e-6)   # an unreached frame: as near as the arm goes
        p = pole - (n @ pole)[:, None] * n
        bad = np.linalg.norm(p, axis=-1) < 1e-6
        p[bad] = -facing - (n[bad] @ -facing)[:, None] * n[bad]
        p = _unit(p)
        cos_a = np.clip((a * a + dist ** 2 - b * b) / (2 * a * dist), -1.0, 1.0)
        E = S + a * (cos_a[:, None] * n + np.sqrt(1 - cos_a ** 2)[:, None] * p)
        h = np.cross(p, n)
        u, v = (E - S) / a, _unit(S + dist[:, None] * n - E)
        u0 = _unit(J_rest[el] - J_rest[sh])
        v0 = _unit(J_rest[wr] - J_rest[el])
        h0 = np.cross([0.0, 1.0, 0.0], u0)   # at rest the elbow points back: flexion brings the forearm forward
        R_up = _frame(u, h) @ _frame(u0, h0).T
        R_fore = _frame(v, h) @ _frame(v0, h0).T
        R_w, _, fingers = placed[s]
        # the forearm's twist, half in the elbow joint and half in the wrist's
        phi = np.unwrap(_twist_angle(np.swapaxes(R_fore, -1, -2) @ R_w, v0))   # continuous: halves never flip
        phi -= 2 * np.pi * np.round(np.median(phi) / (2 * np.pi))
        R_fore = R_fore @ axis_angle_to_matrix(v0 * 0.5 * phi[:, None])
        local[:, sh] = np.swapaxes(Rg[:, parents[sh]], -1, -2) @ R_up
        local[:, el] = np.swapaxes(R_up, -1, -2) @ R_fore
        local[:, wr] = np.swapaxes(R_fore, -1, -2) @ R_w
        for j, R_local in fingers.items():
            local[:, j] = R_local

    Rg, o = chain(parents, J_rest, local, trans)
    err = np.stack([np.linalg.norm(o[:, ids.arm[s][2]] - Jm[s][:, 0], axis=-1) for s in SIDES], axis=1)
    reached = np.stack([np.linalg.norm(o[:, ids.arm[s][2]] - wrist[s], axis=-1) for s in SIDES], axis=1)
    unreached |= reached.max(1) > 1e-6
    pose = matrix_to_axis_angle(local).reshape(T, -1) - np.asarray(model.pose_mean)
    return pose, trans, {"wrist_error": err, "unreached": unreached}


def _hand_lengths(J, chains, tips, wrist):
    """Pose-free proportions of a hand: each bone's length along the five digits (to the tip), each digit's
    base from the wrist, and the spacing of neighbouring digit bases (metres)."""
    out = []
    for c, tip in zip(chains, tips):
        pts = [J[..., c[0], :], J[..., c[1], :], J[..., c[2], :], tip]
        out += [np.linalg.norm(b - a, axis=-1) for a, b in zip(pts[:-1], pts[1:])]
        out.append(np.linalg.norm(pts[0] - J[..., wrist, :], axis=-1))
    bases = [J[..., c[0], :] for c in chains]
    out += [np.linalg.norm(b - a, axis=-1) for a, b in zip(bases[:-1], bases[1:])]
    return np.stack(out, axis=-1)


def matching_hand_shape(body, body_shape, hand, side: str, *, prior: float = 0.01) -> np.ndarray:
    """(S,) shape coefficients of the MANO-convention `hand` whose proportions (bone lengths along each digit,
    digit bases from the wrist and from each other) are nearest the body's own `side` hand at body_shape: the
    hands of one simulated person. prior : metres per unit coefficient (towards the mean hand)."""
    from scipy.optimize import least_squares

    from articap.solvers.lbs import shaped_rest

    ids = _Ids(body)
    vb, Jb = (a[0] for a in shaped_rest(body, body_shape))
    k = 5 * SIDES.index(side)
    tips_b = [vb[body.tip_vertices[k + TIPS.index(f)]] for f in FINGERS]
    target = _hand_lengths(Jb, ids.fingers[side], tips_b, ids.names[f"{side}_wrist"])
    chains = [[1 + 3 * f, 2 + 3 * f, 3 + 3 * f] for f in range(5)]

    def lengths(beta):
        v, J = (a[0] for a in shaped_rest(hand, beta))
        return _hand_lengths(J, chains, [v[hand.tip_vertices[TIPS.index(f)]] for f in FINGERS], 0)

    fit = least_squares(lambda b: np.concatenate([lengths(b) - target, prior * b]), np.zeros(hand.n_shape))
    return fit.x

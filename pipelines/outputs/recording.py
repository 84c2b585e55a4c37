"""A Rerun recording (.rrd) of a solved-sequence folder, for the Rerun viewer (`rerun FILE.rrd`).

Two timelines: `frame` (the capture's own frame numbers) and `time` (seconds from the first frame, from
the rate). Entities:

    world                       view coordinates (right-handed, Z up, as Vicon's world)
    world/markers/<label>       one point per marker (markers.npz), labelled; a measured sample coloured by
                                its residual to the solved model (green 0 mm .. yellow .. red >= RESIDUAL_RED_MM;
                                blue where no model predicts it), a filled sample grey and smaller, a gap no point
    world/object/<part>         the part's canonical mesh (object.json) under a per-frame Transform3D; its
                                vertex colours are the contact labels (contact.npz: touched by the left hand,
                                the right or both); absent where the object is invalid
    world/object/base/axis      the calibrated rotation axis (an arrow in the base's canonical frame)
    world/hands/<side>          the posed hand mesh every valid frame, vertex-coloured by contact (touching
                                the base or the moving part); absent where the hand is invalid
    world/body                  the posed body mesh (body.npz and its model) at the mesh rate (BODY_MESH_RATE
                                unless one is asked for: 13 380 vertices are 160 kB a frame); absent where
                                the body is invalid; its markers are coloured by body.npz's residuals
    plots/...                   per-frame scalars: object residual (mm), articulation (degrees), validity
                                (0/1), each hand's and the body's fitting error (mm), markers seen and filled,
                                hand vertices in contact

Everything is sent with `send_columns`: one call per entity and component for the whole capture (the
hands in pieces of POSE_PIECE frames), no per-frame Python loop. Mesh topology and vertex colours are sent
only at the frames where they change (validity, contact labels), so an entity costs its per-frame numbers
and little more.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from articap.errors import ArticapError

EXTRA_HINT = "the Rerun recording needs rerun-sdk: pip install 'articap[view]'"
RESIDUAL_RED_MM = 5.0
POSE_PIECE = 1024           # hand frames posed and sent at once (bounded memory)
BODY_PIECE = 128            # body frames posed and sent at once (13 380 vertices each)
BODY_MESH_RATE = 30.0       # Hz: the body's mesh when no mesh rate is asked for
MARKER_RADIUS_M = 0.004
FILLED_RGBA = (150, 150, 150, 255)
UNMODELLED_RGBA = (60, 120, 230, 255)
#: contact colours (RGBA 0..255): a hand vertex touching the base / moving part; a part vertex touched by
#: the left / right / both hands
HAND_CONTACT = {1: (230, 40, 40, 255), 2: (250, 200, 30, 255)}
PART_CONTACT = {1: (230, 40, 160, 255), 2: (40, 200, 230, 255), 3: (250, 250, 250, 255)}
ENTITY_RGBA = {"base": (115, 148, 199, 255), "moving": (235, 143, 56, 255), "left": (219, 171, 140, 255),
               "right": (204, 153, 128, 255), "body": (178, 178, 168, 255)}


def import_rerun():
    """The rerun module, or one line naming the extra that installs it."""
    try:
        import rerun
    except ImportError:
        raise ArticapError(EXTRA_HINT) from None
    return rerun


def marker_path(label: str) -> str:
    rr = import_rerun()
    return f"world/markers/{rr.escape_entity_path_part(label)}"


# -- what the recording shows, as arrays -------------------------------------------------------------

def residual_colours(residual_m: np.ndarray) -> np.ndarray:
    """(..., 4) uint8 RGBA of residuals in metres: green at 0, yellow at half RESIDUAL_RED_MM, red at and
    beyond it; UNMODELLED_RGBA where the residual is NaN (no model predicts the marker there)."""
    x = np.clip(np.nan_to_num(residual_m * 1e3 / RESIDUAL_RED_MM, nan=0.0), 0.0, 1.0)
    r = np.clip(2 * x, 0, 1)
    g = np.clip(2 * (1 - x), 0, 1)
    rgb = np.stack([0.1 + 0.85 * r, 0.2 + 0.6 * g, np.full_like(x, 0.2)], axis=-1)
    out = np.concatenate([(255 * rgb).round().astype(np.uint8), np.full(x.shape + (1,), 255, np.uint8)], axis=-1)
    out[np.isnan(residual_m)] = UNMODELLED_RGBA
    return out


def object_marker_residuals(track, labels, positions) -> np.ndarray:
    """(T, M) distance (m) of each measured marker to where the solved object puts it (NaN: not the object's,
    the object invalid, or the marker not seen)."""
    T, M = positions.shape[:2]
    out = np.full((T, M), np.nan)
    column = {lab: i for i, lab in enumerate(labels)}
    obj = track.obj
    for part in sorted(set(obj.marker_parts)):
        own = [(column[lab], k) for k, (lab, p) in enumerate(zip(obj.marker_labels, obj.marker_parts))
               if p == part and lab in column]
        if not own:
            continue
        cols, rows = (np.array(x) for x in zip(*own))
        R, t = track.part_pose(part)
        predicted = np.einsum("tij,mj->tmi", R, obj.marker_positions[rows]) + t[:, None]
        out[:, cols] = np.linalg.norm(positions[:, cols] - predicted, axis=-1)
    return out


def hand_marker_residuals(hands: dict, subject, labels, positions) -> np.ndarray:
    """(T, M) distance (m) of each measured hand marker to the fitted hand's marker (the subject's layout and
    stage I offsets, skinned with the hand: what stage II minimised), NaN elsewhere."""
    from articap.geometry.rotations import axis_angle_to_matrix
    from articap.solvers.hand_fit import hand_rig
    from articap.solvers.kinematics import positions as skinned

    T, M = positions.shape[:2]
    out = np.full((T, M), np.nan)
    column = {lab: i for i, lab in enumerate(labels)}
    for side, d in hands.items():
        rig = hand_rig(d.model, subject.markers, side, shape=d.shape, offsets=subject.offsets)
        keep = [k for k, lab in enumerate(rig.labels) if lab in column]
        if not keep:
            continue
        cols = np.array([column[rig.labels[k]] for k in keep])
        kin = rig.kinematics()
        ok = np.flatnonzero(d.valid)
        for a in range(0, len(ok), POSE_PIECE):
            i = ok[a:a + POSE_PIECE]
            theta = np.concatenate([d.rot[i], d.pose[i]], axis=1) + d.model.pose_mean
            R = axis_angle_to_matrix(theta.reshape(len(i), d.model.n_joints, 3))
            predicted = skinned(kin, R, d.trans[i])[:, keep]
            out[i[:, None], cols[None]] = np.linalg.norm(positions[i][:, cols] - predicted, axis=-1)
    return out


def body_marker_residuals(body: dict, labels) -> np.ndarray:
    """(T, M) distance (m) of each measured body marker to the fitted body's (body.npz's body_residual, what
    stage II minimised) in the columns of `labels`, NaN elsewhere."""
    T = len(np.asarray(body["body_valid"]))
    out = np.full((T, len(labels)), np.nan)
    if "body_residual" not in body or "body_labels" not in body:
        return out
    column = {lab: i for i, lab in enumerate(labels)}
    d = np.linalg.norm(np.asarray(body["body_residual"], float), axis=-1)
    for m, lab in enumerate(body["body_labels"]):
        if str(lab) in column:
            out[:, column[str(lab)]] = d[:, m]
    return out


def _changes(keys: np.ndarray) -> np.ndarray:
    """Rows (of a (T, ...) array) where a row differs from the one before, row 0 included."""
    flat = keys.reshape(len(keys), -1)
    return np.concatenate([[0], np.flatnonzero((flat[1:] != flat[:-1]).any(axis=1)) + 1]).astype(np.int64)


# -- the recording --------------------------------------------------------------------------------

class _Writer:
    def __init__(self, rr, rec, seq):
        self.rr, self.rec, self.seq = rr, rec, seq
        self.rows = np.arange(seq.frames)

    def index(self, rows):
        rr, rows = self.rr, np.asarray(rows, dtype=np.int64)
        return [rr.TimeColumn("frame", sequence=self.seq.first_frame + rows),
                rr.TimeColumn("time", duration=rows / self.seq.rate)]

    def columns(self, path, rows, columns):
        if len(rows):
            self.rec.send_columns(path, indexes=self.index(rows), columns=columns)

    def scalar(self, path, values, name, *, rows=None):
        """A plot series: values (T,) at rows (all frames by default), NaN rows left out."""
        rr = self.rr
        rows = self.rows if rows is None else np.asarray(rows)
        values = np.asarray(values, dtype=np.float64)
        keep = np.isfinite(values)
        self.rec.log(path, rr.SeriesLines(names=name), static=True)
        self.columns(path, rows[keep], rr.Scalars.columns(scalars=values[keep]))

    def markers(self, markers, residual) -> dict:
        rr = self.rr
        pos, vis, filled = markers["positions"], markers["visible"], markers["filled"]
        present = np.isfinite(pos).all(axis=2)
        colour = residual_colours(np.where(vis, residual, np.nan))
        colour[filled] = FILLED_RGBA
        colour[vis & np.isnan(residual)] = UNMODELLED_RGBA
        radius = np.where(filled, 0.6 * MARKER_RADIUS_M, MARKER_RADIUS_M).astype(np.float32)
        for m, label in enumerate(markers["labels"]):
            path = marker_path(label)
            ok = present[:, m]
            self.rec.log(path, rr.Points3D.from_fields(labels=[label]), static=True)
            # one point in the frames the marker is seen or filled, none in a gap
            cols = rr.Points3D.columns(positions=pos[ok, m], colors=colour[ok, m], radii=radius[ok, m])
            self.columns(path, self.rows, cols.partition(ok.astype(np.int64)))
        self.scalar("plots/markers/seen", vis.sum(axis=1), "markers seen")
        self.scalar("plots/markers/filled", filled.sum(axis=1), "markers filled")
        return {"markers": len(markers["labels"])}

    def coloured_mesh(self, path, valid, labels, palette, base_rgba):
        """Triangles and vertex colours at the rows where validity or the labels (T, V) change: the full mesh
        where valid, an empty one where not."""
        rr = self.rr
        V = labels.shape[1]
        keys = _changes(np.concatenate([valid[:, None].astype(np.int8), np.where(valid[:, None], labels, 0)], axis=1))
        lut = np.tile(np.array(base_rgba, np.uint8), (256, 1))
        for k, rgba in palette.items():
            lut[k] = rgba
        ok = valid[keys]
        colours = lut[labels[keys[ok]].astype(np.int64) & 0xFF].reshape(-1, 4)
        self.columns(path, keys, rr.Mesh3D.columns(vertex_colors=colours).partition(np.where(ok, V, 0)))
        return keys

    def geometry(self, path, valid, verts, faces) -> None:
        """A rigid mesh's vertices and triangles, sent where validity changes: there while valid, empty not."""
        rr = self.rr
        keys = _changes(valid.astype(np.int8))
        ok = valid[keys]
        n = int(ok.sum())
        self.columns(path, keys, rr.Mesh3D.columns(vertex_positions=np.tile(verts, (n, 1)))
                     .partition(np.where(ok, len(verts), 0)))
        self.triangles(path, keys, ok, faces)

    def triangles(self, path, keys, ok, faces) -> None:
        rr = self.rr
        self.columns(path, keys, rr.Mesh3D.columns(triangle_indices=np.tile(faces, (int(ok.sum()), 1)))
                     .partition(np.where(ok, len(faces), 0)))

    def part(self, track, part, labels) -> None:
        rr = self.rr
        mesh = track.obj.meshes[part]
        path = f"world/object/{part}"
        T = self.seq.frames
        valid = track.valid
        if valid.any():
            R, t = track.part_pose(part)
            held = np.maximum.accumulate(np.where(valid, np.arange(T), -1))   # invalid rows: the last valid pose
            held[held < 0] = np.flatnonzero(valid)[0]
            self.columns(path, self.rows, rr.Transform3D.columns(translation=t[held], mat3x3=R[held]))
        verts = np.asarray(mesh.vertices, dtype=np.float32)
        self.rec.log(path, rr.Mesh3D.from_fields(vertex_normals=np.asarray(mesh.vertex_normals, np.float32)),
                     static=True)
        if labels is None:
            labels = np.zeros((T, len(verts)), np.int8)
        self.coloured_mesh(path, valid, labels, PART_CONTACT, ENTITY_RGBA.get(part, (200, 200, 200, 255)))
        self.geometry(path, valid, verts, np.asarray(mesh.faces, dtype=np.uint32))

    def axis(self, track) -> None:
        rr = self.rr
        calib = track.calib
        if calib is None:
            return
        p, d = np.asarray(calib.axis_point, float), np.asarray(calib.axis_direction, float)
        v = np.concatenate([np.asarray(m.vertices) for m in track.obj.meshes.values()]) if track.obj.meshes else p[None]
        centre = v.mean(axis=0)
        extent = float(np.ptp(v, axis=0).max()) if len(v) > 1 else 0.1
        length = 1.5 * max(extent, 0.05)
        middle = p + d * float(np.dot(centre - p, d))
        self.rec.log("world/object/base/axis", rr.Arrows3D(origins=[middle - 0.5 * length * d], vectors=[length * d],
                                                           colors=[(255, 60, 60, 255)], radii=0.002,
                                                           labels=["rotation axis"]), static=True)

    def hand(self, side, d, labels, step: int = 1) -> None:
        """The posed hand at every `step`-th frame and wherever its validity changes (the viewer holds the
        last pose in between); contact colours at every frame they change."""
        rr = self.rr
        path = f"world/hands/{side}"
        faces = np.asarray(d.model.faces, dtype=np.uint32)
        V = d.model.n_vertices
        T = self.seq.frames
        if labels is None:
            labels = np.zeros((T, V), np.int8)
        self.coloured_mesh(path, d.valid, labels, HAND_CONTACT, ENTITY_RGBA.get(side, (220, 180, 150, 255)))
        vk = _changes(d.valid.astype(np.int8))
        self.triangles(path, vk, d.valid[vk], faces)
        keyed = np.union1d(np.arange(0, T, step), vk)
        for a in range(0, len(keyed), POSE_PIECE):
            rows = keyed[a:a + POSE_PIECE]
            ok = d.valid[rows]
            v = d.vertices_at(rows[ok]).astype(np.float32).reshape(-1, 3)
            self.columns(path, rows, rr.Mesh3D.columns(vertex_positions=v).partition(np.where(ok, V, 0)))


    def body(self, model, body: dict, step: int = 1) -> None:
        """The posed body at every `step`-th frame and wherever its validity changes (the viewer holds the
        last pose in between), in one colour."""
        from articap.pipelines.outputs.meshes import body_vertices

        rr = self.rr
        path = "world/body"
        valid = np.asarray(body["body_valid"], bool)
        V, T = model.n_vertices, self.seq.frames
        self.rec.log(path, rr.Mesh3D.from_fields(albedo_factor=ENTITY_RGBA["body"]), static=True)
        vk = _changes(valid.astype(np.int8))
        self.triangles(path, vk, valid[vk], np.asarray(model.faces, dtype=np.uint32))
        keyed = np.union1d(np.arange(0, T, step), vk)
        for a in range(0, len(keyed), BODY_PIECE):
            rows = keyed[a:a + BODY_PIECE]
            ok = valid[rows]
            v = body_vertices(model, body, rows[ok]).astype(np.float32).reshape(-1, 3)
            self.columns(path, rows, rr.Mesh3D.columns(vertex_positions=v).partition(np.where(ok, V, 0)))


def _contact_labels(seq) -> tuple[dict, str | None]:
    """{key: (T, V) int8 over the sequence's rows} of contact.npz (rows outside its frames 0), and its path."""
    from articap.pipelines.files.contact_file import read_contact

    path = seq.folder / "contact.npz"
    if not path.is_file():
        return {}, None
    keys = ("left_part", "right_part", "base_hand", "moving_hand")
    z = read_contact(path)
    start = int(z["frame_start"]) if "frame_start" in z else seq.first_frame
    out = {}
    for k in keys:
        if k not in z:
            continue
        a = np.asarray(z[k])
        if a.ndim != 2:
            raise ArticapError(f"{path}: {k} has shape {a.shape}, expected (frames, vertices)")
        full = np.zeros((seq.frames, a.shape[1]), np.int8)
        lo = start - seq.first_frame
        src = np.arange(len(a))
        dst = src + lo
        ok = (dst >= 0) & (dst < seq.frames)
        full[dst[ok]] = a[src[ok]]
        out[k] = full
    return out, str(path)


def write_recording(seq_dir, path, *, mesh_rate: float | None = None, application_id: str = "articap") -> dict:
    """Write the Rerun recording of a solved-sequence folder (module docstring) atomically to `path`.
    mesh_rate : the hands and the body posed at this many frames per second (every k-th frame, k = round(rate /
    mesh_rate), and wherever validity changes); None: the hands every frame, the body at BODY_MESH_RATE. Markers,
    parts, colours and plots keep every frame.
    -> {"path", "frames", "markers", "contact": bool, "hand_step", "body_step" (None: no body), "seconds"}."""
    import time

    from articap.capture.formats.atomic import atomic_path
    from articap.pipelines.files.sequence_folder import opened
    from articap.pipelines.outputs.meshes import body_mesh, sequence_markers

    rr = import_rerun()
    t0 = time.perf_counter()
    seq = opened(seq_dir)
    if seq.frames == 0:
        raise ArticapError(f"{seq.folder}: the sequence has no frames; nothing to record")
    track, hands = seq.object_track, seq.hand_tracks
    markers = sequence_markers(seq.folder, seq.first_frame, seq.frames)
    body = body_mesh(seq)
    if track is None and not hands and markers is None and body is None:
        raise ArticapError(f"{seq.folder}: no object.npz, hands.npz, body.npz or markers.npz; nothing to record")
    if mesh_rate is not None and not (np.isfinite(mesh_rate) and mesh_rate > 0):
        raise ArticapError(f"Rerun recording: mesh rate must be a positive number (Hz), got {mesh_rate!r}")
    step = 1 if mesh_rate is None else max(1, int(round(seq.rate / mesh_rate)))
    body_step = max(1, int(round(seq.rate / (BODY_MESH_RATE if mesh_rate is None else mesh_rate))))
    contact, contact_path = _contact_labels(seq)
    if track is not None and any(contact.get(f"{p}_hand") is not None and contact[f"{p}_hand"].shape[1] !=
                                 len(track.obj.meshes[p].vertices) for p in track.obj.meshes):
        raise ArticapError(f"{contact_path}: its part labels do not match object {track.obj.name}'s meshes")
    for side, d in hands.items():
        lab = contact.get(f"{side}_part")
        if lab is not None and lab.shape[1] != d.model.n_vertices:
            raise ArticapError(f"{contact_path}: {side}_part has {lab.shape[1]} vertices, the {side} hand "
                               f"{d.model.n_vertices}")

    path = Path(path)
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(application_id, recording_id=f"{seq.name}", send_properties=False)
        rec.save(str(tmp))
        w = _Writer(rr, rec, seq)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        stats = {"frames": seq.frames, "markers": 0, "contact": bool(contact), "hand_step": step,
                 "body_step": None if body is None else body_step}
        if markers is not None:
            residual = np.full(markers["visible"].shape, np.nan)
            if track is not None and track.obj.has_markers:
                r = object_marker_residuals(track, markers["labels"], markers["positions"])
                residual = np.where(np.isnan(residual), r, residual)
            subject = _subject(seq) if hands else None
            if subject is not None:
                r = hand_marker_residuals(hands, subject, markers["labels"], markers["positions"])
                residual = np.where(np.isnan(residual), r, residual)
            if body is not None:
                residual = np.where(np.isnan(residual), body_marker_residuals(body[1], markers["labels"]), residual)
            stats.update(w.markers(markers, residual))
        if track is not None:
            from articap.pipelines.files.project import meshless_parts

            if not meshless_parts(track.obj):
                for part in track.obj.meshes:
                    w.part(track, part, contact.get(f"{part}_hand"))
                w.axis(track)
            a = np.load(seq.object_npz)
            w.scalar("plots/object/articulation_deg", np.degrees(np.where(track.valid, track.arti, np.nan)),
                     "articulation (degrees)")
            if "residual_mm" in a.files:
                w.scalar("plots/object/residual_mm", a["residual_mm"].astype(np.float64), "object residual (mm)")
            w.scalar("plots/object/valid", track.valid.astype(np.float64), "object valid")
        for side, d in hands.items():
            lab = contact.get(f"{side}_part")
            w.hand(side, d, lab, step)
            with np.load(seq.hands_npz) as z:
                if f"{side}_fitting_err" in z.files:
                    w.scalar(f"plots/{side}/fitting_err_mm", 1e3 * z[f"{side}_fitting_err"].astype(np.float64),
                             f"{side} hand fitting error (mm)")
            w.scalar(f"plots/{side}/valid", d.valid.astype(np.float64), f"{side} hand valid")
            if lab is not None:
                w.scalar(f"plots/contact/{side}_vertices", np.where(d.valid, (lab > 0).sum(axis=1), np.nan),
                         f"{side} hand vertices in contact")
        if body is not None:
            model, b = body
            w.body(model, b, body_step)
            valid = np.asarray(b["body_valid"], bool)
            w.scalar("plots/body/fitting_err_mm", np.where(valid, 1e3 * np.asarray(b["body_fitting_err"], float), np.nan),
                     "body fitting error (mm)")
            w.scalar("plots/body/valid", valid.astype(np.float64), "body valid")
        rec.flush()
        rec.disconnect()
    stats.update(path=path, seconds=time.perf_counter() - t0)
    return stats


def _subject(seq):
    """The subject whose layout the hand markers follow (None when the sequence has none or it has no markers)."""
    if seq.subject_dir is None:
        return None
    from articap.pipelines.files.project import read_subject

    subject = read_subject(seq.subject_dir, hands_optional=True)
    return subject if subject.markers else None

"""The QA report of one solved-sequence folder: report.html, self-contained (images embedded as base64 PNG,
no external URL), for a person deciding whether a sequence is good enough for the dataset.

It shows, each when its inputs are there (and says which are not, rather than failing):
  summary   markers and cleaning (markers.npz, clean.json), invalid frames per entity with their ranges
            in the capture's own frame numbers (object.npz, hands.npz), residuals, contact, stage times
            (manifest.json), and a per-marker gap table;
  plots     over the capture's frames: object marker residual, articulation angle (degrees), hand
            fitting error per side, markers seen, and contact per finger (the share of each finger's
            vertices in contact per frame; a vertex belongs to the joint of its largest skinning weight,
            the joint to a finger by MANO's order, articap.sim.hands.joint_finger);
  heatmaps  contact_hands.png and contact_object.png as `articap contact` drew them;
  stills    the fitted object parts and hands with the observed markers at a few frames, drawn by the
            heatmaps' painter renderer (pipelines/heatmaps.py, matplotlib's Agg canvas).

Time: 0.8-0.9 s for a 2800-frame sequence with both hands, an object and contact (bench/bench_exports.py).
"""
from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from articap.capture.layout import PARTS, SIDES
from articap.errors import ArticapError

REPORT_FILE = "report.html"
STILLS = 4
#: finger groups in the contact plot, top to bottom
FINGER_ROWS = ("thumb", "index", "middle", "ring", "pinky", "palm")
_ENTITIES = (*PARTS, *SIDES)

CSS = """
body{font-family:system-ui,Helvetica,Arial,sans-serif;margin:24px;color:#222;max-width:1200px}
h1{font-size:22px;margin-bottom:4px} h2{font-size:17px;margin-top:28px;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:8px 0} td,th{border:1px solid #ccc;padding:3px 8px;text-align:left;
vertical-align:top;font-size:13px} th{background:#f0f0f0} .num{text-align:right;font-variant-numeric:tabular-nums}
.missing{background:#fff4d6;border:1px solid #e0b84c;padding:8px 12px;margin:12px 0}
.bad{color:#b00020} img{max-width:100%;border:1px solid #ddd;margin:6px 0} .meta{color:#666;font-size:13px}
"""


# -- reading what is there -------------------------------------------------------------------------

def _npz(path: Path, wanted=None) -> dict | None:
    """The arrays of an npz file (those whose names `wanted(name)` accepts, when given), or None when it is
    absent; ArticapError when damaged. The page reads only what it shows, so a long capture's per-frame
    joints and marker positions are not held twice."""
    from articap.pipelines.files.npz import npz_keys, read_npz

    if wanted is None or not path.is_file():
        return read_npz(path, absent_ok=True)
    return read_npz(path, [k for k in npz_keys(path) if wanted(k)])


class _Contact:
    """What the report shows of contact.npz, read a piece of frames at a time (articap.pipelines.files.contact_file):
    only the hands' labels and their distances' first column are decoded, never the whole file."""

    def __init__(self, path: Path):
        from articap.pipelines.files.contact_file import ContactFile

        self.path = path
        with ContactFile(path) as f:
            self.threshold_m = float(f.scalars.get("threshold_m", np.nan))
            self.sides = [s for s in SIDES if f"{s}_part" in f.keys and f"{s}_distance" in f.keys]
            self.valid = {s: 0 for s in self.sides}
            self.touching = {s: 0 for s in self.sides}
            keys = [f"{s}_{k}" for s in self.sides for k in ("part", "distance")]
            for _, a in f.pieces(keys):
                for s in self.sides:
                    lab, dist = a[f"{s}_part"], a[f"{s}_distance"]
                    ok = np.isfinite(dist[:, 0]) if dist.size else np.zeros(len(lab), bool)
                    self.valid[s] += int(ok.sum())
                    self.touching[s] += int(((lab > 0).any(axis=1) & ok).sum())

    def __contains__(self, key) -> bool:
        return key in {f"{s}_part" for s in self.sides}

    def finger_share(self, side: str, groups: np.ndarray) -> np.ndarray:
        """finger_contact of a hand's labels, (T, len(FINGER_ROWS)), a piece of frames at a time."""
        from articap.pipelines.files.contact_file import ContactFile

        with ContactFile(self.path) as f:
            parts = [finger_contact(a[f"{side}_part"], groups) for _, a in f.pieces([f"{side}_part"])]
        return np.concatenate(parts) if parts else np.zeros((0, len(FINGER_ROWS)), np.float32)


def _contact(path: Path) -> _Contact | None:
    return _Contact(path) if path.is_file() else None


def _json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        out = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as e:
        raise ArticapError(f"{path}: not readable JSON ({e})") from None
    if not isinstance(out, dict):
        raise ArticapError(f"{path}: expected a JSON object")
    return out


class _Inputs:
    """What the folder holds; every reader's failure becomes a line in `missing`."""

    def __init__(self, folder: Path, seq=None):
        self.folder = folder
        self.missing: list[str] = []
        self.seq = seq if seq is not None else self._try("sequence.json", self._sequence)
        raw = self._try("sequence.json", lambda: _json(folder / "sequence.json"), quiet=True) or {}
        self.clean = self._try("clean.json", lambda: _json(folder / "clean.json"))
        self.manifest = self._try("manifest.json", lambda: _json(folder / "manifest.json"))
        self.object = self._try("object.npz", lambda: _npz(folder / "object.npz"))
        self.hands = self._try("hands.npz", lambda: _npz(folder / "hands.npz",
                                                         lambda k: k.endswith(("_valid", "_fitting_err", "_bridged",
                                                                                  "_uncertainty_mm"))))
        self.contact = self._try("contact.npz", lambda: _contact(folder / "contact.npz"))
        self.body = self._try("body.npz", lambda: _npz(folder / "body.npz")) if (folder / "body.npz").is_file() else None
        # its frame numbers, rate and source here; its samples aligned to the rows below (sequence_markers)
        raw_markers = self._try("markers.npz", lambda: _npz(folder / "markers.npz",
                                                            lambda k: k in ("first_frame", "rate", "source")))
        # the capture's frame numbers and rate: sequence.json, else the cleaned capture, else rows
        src = [raw, raw_markers or {}, self.clean or {}]
        self.name = str(raw.get("name") or folder.name)
        self.first_frame = next((int(s["first_frame"]) for s in src if "first_frame" in s), 0)
        self.rate = next((float(s["rate"]) for s in src if "rate" in s), None)
        lengths = [len(a["valid"]) for a in [self.object] if a is not None and "valid" in a]
        lengths += [len(v) for k, v in (self.hands or {}).items() if k.endswith("_valid")]
        self.frames = int(raw.get("frames") or (lengths[0] if lengths else 0) or
                          (self._marker_rows(folder) if raw_markers is not None else 0))
        self.markers, self.source = None, ""
        if raw_markers is not None:
            from articap.pipelines.outputs.meshes import sequence_markers

            self.markers = self._try("markers.npz", lambda: sequence_markers(folder, self.first_frame, self.frames))
            self.source = str(raw_markers.get("source", ""))
        self.sides = [s for s in SIDES if self.hands is not None and f"{s}_valid" in self.hands]
        self.track, self.hand_tracks = None, {}
        if self.seq is not None:
            self.track = self._try("the object model", lambda: self.seq.object_track)
            self.hand_tracks = self._try("the hand model", lambda: self.seq.hand_tracks) or {}
        for name, what, present in (
                ("markers.npz", "no marker counts, markers-seen plot or observed markers in the stills",
                 raw_markers is not None),
                ("clean.json", "no gap, spike and swap counts", self.clean is not None),
                ("object.npz", "no object rows, residual and articulation plots or object in the stills",
                 self.object is not None),
                ("hands.npz", "no hand rows, fitting-error plot or hands in the stills", self.hands is not None),
                ("contact.npz", "no contact rows or contact-per-finger plot", self.contact is not None),
                ("manifest.json", "no stage times", self.manifest is not None)):
            if not present and not any(m.startswith(name) for m in self.missing):
                self.missing.append(f"{name} absent: {what}")
        for png in ("contact_hands.png", "contact_object.png"):
            if not (folder / png).is_file():
                self.missing.append(f"{png} absent: no heatmap")

    def _marker_rows(self, folder: Path) -> int:
        """The rows of markers.npz (only when no other file says how many frames the sequence has)."""
        z = self._try("markers.npz", lambda: _npz(folder / "markers.npz", lambda k: k == "visible")) or {}
        return len(z["visible"]) if "visible" in z else 0

    def _sequence(self):
        from articap.pipelines.files.sequence_folder import read_sequence

        return read_sequence(self.folder)

    def _try(self, what: str, read, quiet: bool = False):
        try:
            return read()
        except ArticapError as e:
            if not quiet:
                self.missing.append(f"{what} unusable: {e}")
            return None

    def bridged(self, entity: str) -> np.ndarray | None:
        """(T,) bool of the frames the sequence estimate bridged for "object" or a side, None when not recorded."""
        src, key = (self.object, "bridged") if entity == "object" else (self.hands, f"{entity}_bridged")
        return src[key].astype(bool) if src is not None and key in src else None

    def valid(self, entity: str) -> np.ndarray | None:
        """(T,) bool of "object" or a side, None when absent."""
        if entity == "object":
            return None if self.object is None else self.object["valid"].astype(bool)
        return None if self.hands is None else self.hands[f"{entity}_valid"].astype(bool)


# -- numbers ---------------------------------------------------------------------------------------

def frame_ranges(bad: np.ndarray, first_frame: int, limit: int = 12) -> str:
    """Runs of True in bad (T,) as the capture's frame numbers, inclusive: "1040-1059, 1200"; "none"."""
    from articap.capture.summary import format_ranges

    return format_ranges(bad, limit, " (+{extra} more runs)", first=first_frame, none="none")


NO_MARKERS = "none: the sequence has no markers (poses imported, not solved from markers)"


def _stats(x, valid=None) -> str:
    """Median, 95th percentile and max of x over the valid frames. Valid frames without any value are a
    sequence without markers (import-arctic's residual_mm, a MANO file without fitting_err), not invalid ones."""
    x = np.asarray(x, dtype=np.float64)
    if valid is not None:
        if not valid.any():
            return "no valid frame"
        x = x[valid]
    x = x[np.isfinite(x)]
    if not x.size:
        return "no valid frame" if valid is None else NO_MARKERS
    return f"median {np.median(x):.2f}, 95% {np.percentile(x, 95):.2f}, max {x.max():.2f}"


def finger_groups(model) -> np.ndarray:
    """(V,) index into FINGER_ROWS of each hand vertex: the finger of its largest skinning weight's joint
    in MANO's order (the wrist's vertices are the palm; a tree of other than 16 joints is all palm)."""
    from articap.sim.hands import joint_finger

    joint = np.argmax(np.asarray(model.weights), axis=1)
    names = [joint_finger(j) if model.n_joints == 16 else None for j in range(model.n_joints)]
    lookup = np.array([FINGER_ROWS.index(n) if n else FINGER_ROWS.index("palm") for n in names])
    return lookup[joint]


def finger_contact(label: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """(T, len(FINGER_ROWS)) share of each group's vertices in contact (label > 0) per frame."""
    onehot = np.zeros((len(groups), len(FINGER_ROWS)))
    onehot[np.arange(len(groups)), groups] = 1.0
    sizes = np.maximum(onehot.sum(axis=0), 1.0)
    return ((np.asarray(label) > 0).astype(np.float32) @ onehot) / sizes


# -- HTML pieces -----------------------------------------------------------------------------------

def _e(x) -> str:
    return html.escape(str(x))


def _table(rows, header=None) -> str:
    """rows: lists of cells, already HTML."""
    out = ["<table>"]
    if header:
        out.append("<tr>" + "".join(f"<th>{_e(h)}</th>" for h in header) + "</tr>")
    out += ["<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows]
    return "\n".join(out + ["</table>"])


def _png(fig, alt: str = "") -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return _img(buf.getvalue(), alt)


def _img(data: bytes, alt: str = "") -> str:
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{base64.b64encode(data).decode()}">'


def _summary(inp: _Inputs) -> str:
    rows = []

    def add(what, value):
        rows.append([_e(what), value])
    T = inp.frames
    add("frames", f'<span id="frames">{T}</span> (capture frames {inp.first_frame}-{inp.first_frame + T - 1}'
        + (f", {T / inp.rate:.1f} s at {inp.rate:g} Hz)" if inp.rate else ")"))
    if inp.markers is not None:
        vis = inp.markers["visible"]
        obj_labels = set(str(s) for s in inp.object["labels"]) if inp.object is not None and "labels" in inp.object else set()
        n_obj = sum(lab in obj_labels for lab in inp.markers["labels"])
        add("markers", f'<span id="markers">{len(inp.markers["labels"])}</span> ({n_obj} on the object, '
            f'{len(inp.markers["labels"]) - n_obj} other); seen in {100 * vis.mean():.1f}% of samples, '
            f'filled in {100 * inp.markers["filled"].mean():.1f}%')
    if inp.clean is not None:
        c = inp.clean.get("counts", {})
        add("gaps filled", f'<span id="gaps-filled">{c.get("gaps_filled", 0)}</span> gaps, '
            f'{c.get("samples_filled", 0)} samples (up to {inp.clean.get("max_gap_frames", "?")} frames)')
        add("gaps left", f'<span id="gaps-left">{c.get("gaps", 0) - c.get("gaps_filled", 0)}</span> gaps, '
            f'<span id="samples-missing">{c.get("samples_missing", 0)}</span> samples')
        add("spikes / swaps / jumps", f'{c.get("spikes", 0)} / {c.get("swaps", 0)} / {c.get("jumps", 0)}')
    bridged = {e: inp.bridged(e) for e in (["object"] if inp.object is not None else []) + inp.sides}
    for entity in bridged:
        ok = inp.valid(entity)
        if bridged[entity] is not None:
            ok = ok | bridged[entity]
        n_bad = int((~ok).sum())
        cls = ' class="bad"' if n_bad else ""
        add(f"invalid frames: {entity if entity == 'object' else entity + ' hand'}",
            f'<span{cls} id="invalid-count-{entity}">{n_bad}</span> of {len(ok)}: '
            f'<span id="invalid-{entity}">{_e(frame_ranges(~ok, inp.first_frame))}</span>')
    for entity, b in bridged.items():
        if b is None or not b.any():
            continue
        src = inp.object if entity == "object" else {k[len(entity) + 1:]: v for k, v in inp.hands.items()
                                                      if k.startswith(entity + "_")}
        unc = src["uncertainty_mm"][b] if "uncertainty_mm" in src else np.full(1, np.nan)
        what = "object" if entity == "object" else f"{entity} hand"
        add(f"bridged frames: {what}", f'<span id="bridged-count-{entity}">{int(b.sum())}</span>: '
            f'<span id="bridged-{entity}">{_e(frame_ranges(b, inp.first_frame))}</span> (too few markers, estimated '
            f'by the sequence; uncertainty up to {np.nanmax(unc):.2f} mm)')
    if inp.object is not None and "residual_mm" in inp.object:
        res = _stats(inp.object["residual_mm"], inp.valid("object"))
        add("object marker residual (mm)", f'<span id="residual-object">{res}</span>')
    for side in inp.sides:
        key = f"{side}_fitting_err"
        if key in inp.hands:
            err = _stats(1e3 * inp.hands[key], inp.valid(side))
            add(f"{side} hand fitting error (mm)", f'<span id="residual-{side}">{err}</span>')
    if inp.contact is not None:
        for side in inp.contact.sides:
            add(f"{side} hand in contact", f'<span id="contact-{side}">{inp.contact.touching[side]}</span> of '
                f'{inp.contact.valid[side]} valid frames (threshold {1e3 * inp.contact.threshold_m:g} mm)')
    return _table(rows, ["", "value"])


def _warnings(inp: _Inputs) -> str:
    """Every warning the stages on record raised (the manifest keeps them with the stage)."""
    stages = (inp.manifest or {}).get("stages") or {}
    rows = [[_e(name), _e(w)] for name, s in stages.items() for w in s.get("warnings", ())]
    if not rows:
        return '<p id="warnings">No stage raised a warning.</p>'
    return f'<p id="warnings">{len(rows)} warning{"s" if len(rows) != 1 else ""}:</p>' + _table(rows, ["stage", "warning"])


def _stage_times(inp: _Inputs) -> str:
    if inp.manifest is None:
        return "<p>No manifest.json: stage times unknown.</p>"
    stages = inp.manifest.get("stages") or {}
    rows = [[_e(name), f'<span class="num" id="stage-{_e(name)}">{float(s.get("seconds", np.nan)):.2f}</span>',
             _e(s.get("version", "")), _e(s.get("finished", ""))] for name, s in stages.items()]
    total = sum(float(s.get("seconds", 0)) for s in stages.values())
    rows.append(["<b>total</b>", f"<b>{total:.2f}</b>", "", ""])
    return _table(rows, ["stage", "seconds", "version", "finished"])


def body_marker_rows(body: dict) -> list[tuple]:
    """Per body marker (worst median first): (label, seen % of the valid frames, median, 95th percentile and
    max of its residual distance in mm) from body.npz's body_labels and body_residual (T, M, 3) metres."""
    d = np.linalg.norm(np.asarray(body["body_residual"], float), axis=-1) * 1e3   # (T, M) mm, NaN unseen
    v = np.asarray(body["body_valid"], bool)
    d = d[v]
    rows = []
    for m, lab in enumerate(body["body_labels"]):
        x = d[:, m][np.isfinite(d[:, m])]
        seen = 100.0 * len(x) / max(len(d), 1)
        rows.append((str(lab), seen) + ((float(np.median(x)), float(np.percentile(x, 95)), float(x.max()))
                                        if len(x) else (np.nan, np.nan, np.nan)))
    return sorted(rows, key=lambda r: -np.nan_to_num(r[2], nan=np.inf))


#: mm: a valid body frame whose fitting error is above this and BODY_SUSPECT_RATIO x the median is flagged
BODY_SUSPECT_MM = 5.0
BODY_SUSPECT_RATIO = 3.0


def body_suspect(body: dict) -> np.ndarray:
    """(T,) bool: valid body frames fitted far worse than the rest (fitting error above BODY_SUSPECT_MM and
    BODY_SUSPECT_RATIO times the median of the valid frames): a limb lost while its markers were hidden, a
    swapped label."""
    v = np.asarray(body["body_valid"], bool)
    err = np.asarray(body["body_fitting_err"], float) * 1e3
    if not v.any():
        return np.zeros(len(v), bool)
    med = float(np.nanmedian(err[v]))
    return v & (err > max(BODY_SUSPECT_MM, BODY_SUSPECT_RATIO * med))


def _body_figure(inp: _Inputs, b: dict, order: list) -> str:
    """Per frame: the body's fitting error (red: invalid frames, orange: flagged ones) and every marker's
    residual distance (rows worst median first), mm."""
    frames = inp.first_frame + np.arange(len(b["body_valid"]))
    v = np.asarray(b["body_valid"], bool)
    fig = _figure(11, 1.8 + 0.11 * len(order) + 0.8)
    top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [1.8, 0.11 * len(order) + 0.2]})
    top.plot(frames, np.where(v, np.asarray(b["body_fitting_err"], float) * 1e3, np.nan), lw=0.8, color="k")
    _shade_invalid(top, frames, v)
    sus = body_suspect(b)
    if sus.any():
        top.fill_between(frames, 0, 1, where=sus, transform=top.get_xaxis_transform(), color="tab:orange",
                         alpha=0.3, step="mid", linewidth=0)
    top.set_ylabel("mm")
    top.set_title("body fitting error per frame (red: invalid, orange: flagged)", fontsize=9, loc="left")
    labels = [str(x) for x in b["body_labels"]]
    d = np.linalg.norm(np.asarray(b["body_residual"], float), axis=-1) * 1e3
    img = d[:, [labels.index(lab) for lab in order]].T
    finite = img[np.isfinite(img)]
    im = bottom.imshow(img, aspect="auto", cmap="viridis", interpolation="nearest", vmin=0,
                       vmax=float(np.percentile(finite, 99)) if finite.size else 1.0,
                       extent=(frames[0] - 0.5, frames[-1] + 0.5, len(order) - 0.5, -0.5))
    bottom.set_yticks(range(len(order)), order, fontsize=6)
    bottom.set_title("residual per marker and frame, mm (white: unseen or invalid)", fontsize=9, loc="left")
    bottom.set_xlabel("capture frame")
    fig.colorbar(im, ax=bottom, fraction=0.02, pad=0.01)
    for ax in (top, bottom):
        ax.tick_params(labelsize=8)
    return _png(fig)


def _body(inp: _Inputs) -> str:
    """The body fit: valid, invalid and flagged frames, fitting error over frames, the residual per marker
    (median, 95 %, max; and per frame, as a picture)."""
    b = inp.body
    v = np.asarray(b["body_valid"], bool)
    sus = body_suspect(b)
    cls, cls_sus = (' class="bad"' if x.any() else "" for x in (~v, sus))
    head = (f"<p>model {_e(str(b['body_model']))}, {int(v.sum())} of {len(v)} frames valid; fitting error (mm) per "
            f'frame: <span id="residual-body">{_stats(np.asarray(b["body_fitting_err"], float) * 1e3, v)}</span></p>'
            f'<p>invalid frames (too few body markers): <span{cls} id="invalid-count-body">{int((~v).sum())}</span>'
            f': <span id="invalid-body">{_e(frame_ranges(~v, inp.first_frame))}</span><br>'
            f'frames flagged (fitting error above {BODY_SUSPECT_MM:g} mm and {BODY_SUSPECT_RATIO:g}x the median): '
            f'<span{cls_sus} id="suspect-count-body">{int(sus.sum())}</span>: '
            f'<span id="suspect-body">{_e(frame_ranges(sus, inp.first_frame))}</span></p>')
    if "body_residual" not in b:
        return head
    marker_rows = body_marker_rows(b)
    rows = [[_e(lab), f"{seen:.1f}"] + [f"{x:.2f}" for x in r] for lab, seen, *r in marker_rows]
    figure = _body_figure(inp, b, [r[0] for r in marker_rows]) if v.any() else ""
    return head + figure + (f"<details open><summary>residual per body marker ({len(rows)}, worst first)</summary>"
                            + _table(rows, ["marker", "seen %", "median mm", "95% mm", "max mm"]) + "</details>")


def _marker_table(inp: _Inputs) -> str:
    if inp.clean is None or not inp.clean.get("markers"):
        return ""
    seen = {}
    if inp.markers is not None:
        seen = dict(zip(inp.markers["labels"], 100 * inp.markers["visible"].mean(axis=0)))
    per = inp.clean["markers"]
    order = sorted(per, key=lambda k: -per[k].get("samples_missing", 0))
    rows = [[_e(lab), f'{seen.get(lab, float("nan")):.1f}'] +
            [str(per[lab].get(k, 0)) for k in ("gaps", "samples_filled", "samples_missing", "longest_missing",
                                                 "spikes", "swaps", "jumps")] for lab in order]
    head = ["marker", "seen %", "gaps", "filled", "missing", "longest gap left", "spikes", "swaps", "jumps"]
    return f"<details><summary>per marker ({len(rows)}, most missing first)</summary>{_table(rows, head)}</details>"


# -- figures ---------------------------------------------------------------------------------------

def _figure(width, height):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=90)


def _shade_invalid(ax, frames, ok):
    if ok is not None and not ok.all():
        ax.fill_between(frames, 0, 1, where=~ok, transform=ax.get_xaxis_transform(), color="#b00020",
                        alpha=0.12, step="mid", linewidth=0)


def marker_comparison(inp: _Inputs, seconds: float = 2.0):
    """One object marker (the one farthest from the markers' centre, on the moving part when there is one) as
    the sequence estimate and the per-frame solve place it, and as observed, over `seconds` around the
    marker's fastest motion -> (label, rows (W,), per_frame - sequence (W,) mm, observed - sequence (W,) mm),
    or None without a sequence estimate in object.npz."""
    from articap.geometry.rotations import axis_angle_to_matrix
    from articap.solvers.object_solve import pose_part

    track = inp.track
    if inp.object is None or "per_frame" not in inp.object or track is None or not track.valid.any():
        return None
    obj, calib = track.obj, track.calib
    part = "moving" if not obj.is_rigid and obj.part_mask("moving").any() and calib is not None else "base"
    idx = np.flatnonzero(obj.part_mask(part))
    X = np.asarray(obj.marker_positions, dtype=np.float64)
    k = int(idx[np.argmax(np.linalg.norm(X[idx] - X.mean(axis=0), axis=1))])
    label = obj.marker_labels[k]
    s = X[k:k + 1].copy()
    if part == "moving" and label in getattr(calib, "moving_rest", {}):
        s[0] = calib.moving_rest[label]
    pf = np.asarray(inp.object["per_frame"], dtype=np.float64)
    seq = pose_part(s, part, np.where(track.valid[:, None, None], track.R, np.nan), track.trans, track.arti, calib)[:, 0]
    okp = np.isfinite(pf).all(axis=1)
    per = pose_part(s, part, axis_angle_to_matrix(np.where(okp[:, None], pf[:, 1:4], 0.0)), np.where(okp[:, None], pf[:, 4:7], np.nan),
                    np.where(okp, pf[:, 0], np.nan), calib)[:, 0]
    obs = np.full_like(seq, np.nan)
    if inp.markers is not None:
        names = [str(n) for n in inp.markers["labels"]]
        col = next((i for i, n in enumerate(names) if n == label or n.rsplit(":", 1)[-1] == label), None)
        if col is not None:
            obs = np.where(inp.markers["visible"][:, col, None], inp.markers["positions"][:, col], np.nan)
    speed = np.linalg.norm(np.diff(seq, axis=0), axis=1)
    if not np.isfinite(speed).any():
        return None
    W = max(int(seconds * (inp.rate or 120.0)), 3)
    mid = int(np.nanargmax(speed))
    lo = int(np.clip(mid - W // 2, 0, max(len(seq) - W, 0)))
    sl = slice(lo, lo + W)
    return (label, np.arange(len(seq))[sl], 1e3 * np.linalg.norm(per[sl] - seq[sl], axis=1),
            1e3 * np.linalg.norm(obs[sl] - seq[sl], axis=1))


def _plots(inp: _Inputs) -> str:
    frames = inp.first_frame + np.arange(inp.frames)
    panels = []    # (title, draw(ax))
    window = []    # the same, on their own time axis
    if inp.object is not None:
        ok = inp.valid("object")
        bridged = inp.object["bridged"].astype(bool) if "bridged" in inp.object else np.zeros_like(ok)
        if "residual_mm" in inp.object and np.isfinite(inp.object["residual_mm"]).any():   # none: no markers
            def residual(ax, ok=ok):
                ax.plot(frames, np.where(ok, inp.object["residual_mm"], np.nan), lw=0.8)
                ax.set_ylabel("mm")
                _shade_invalid(ax, frames, ok)
            panels.append(("object marker residual (red: invalid frames)", residual))

        def arti(ax, ok=ok):
            ax.plot(frames, np.degrees(np.where(ok | bridged, inp.object["arti"], np.nan)), lw=0.8, color="tab:orange")
            ax.set_ylabel("deg")
            _shade_invalid(ax, frames, ok | bridged)
            if bridged.any():
                ax.fill_between(frames, 0, 1, where=bridged, transform=ax.get_xaxis_transform(), color="tab:blue",
                                alpha=0.15, step="mid", linewidth=0)
        panels.append(("articulation angle" + (" (blue: bridged frames)" if bridged.any() else ""), arti))
        cmp = inp._try("the per-frame comparison", lambda: marker_comparison(inp))
        if cmp is not None:
            label, rows, per, obs = cmp

            def compare(ax, rows=rows, per=per, obs=obs):
                ax.plot(inp.first_frame + rows, obs, ".", ms=2, color="#888", label="observed")
                ax.plot(inp.first_frame + rows, per, lw=0.8, color="tab:red", label="per-frame solve")
                ax.axhline(0.0, lw=1.2, color="tab:blue", label="sequence estimate")
                ax.set_ylabel("mm")
                ax.legend(fontsize=8, loc="upper right", ncol=3)
            window.append((f"marker {label}: distance from the sequence estimate, per-frame RMS "
                           f"{np.sqrt(np.nanmean(per ** 2)):.2f} mm (its fastest {len(rows) / (inp.rate or 120.0):.0f} s)",
                           compare))
    if any(f"{s}_fitting_err" in inp.hands for s in inp.sides):
        def fit(ax):
            for side in inp.sides:
                ax.plot(frames, np.where(inp.valid(side), 1e3 * inp.hands[f"{side}_fitting_err"], np.nan), lw=0.8,
                        label=f"{side} hand")
            ax.set_ylabel("mm")
            ax.legend(fontsize=8, loc="upper right")
        panels.append(("hand fitting error", fit))
    if inp.markers is not None:
        def seen(ax):
            ax.plot(frames, inp.markers["visible"].sum(axis=1), lw=0.8, color="k", label="seen")
            ax.plot(frames, (inp.markers["visible"] | inp.markers["filled"]).sum(axis=1), lw=0.8, color="tab:green",
                    label="seen or filled")
            ax.axhline(len(inp.markers["labels"]), color="#999", lw=0.5)
            ax.set_ylabel("markers")
            ax.legend(fontsize=8, loc="lower right")
        panels.append(("markers seen per frame", seen))
    if inp.contact is not None:
        for side in inp.sides:
            if f"{side}_part" not in inp.contact or side not in inp.hand_tracks:
                continue
            share = inp.contact.finger_share(side, finger_groups(inp.hand_tracks[side].model))

            def contact(ax, share=share):
                ax.imshow(share.T, aspect="auto", cmap="YlOrRd", vmin=0, vmax=max(share.max(), 1e-6),
                          interpolation="nearest", extent=(frames[0] - 0.5, frames[-1] + 0.5, len(FINGER_ROWS) - 0.5,
                                                           -0.5))
                ax.set_yticks(range(len(FINGER_ROWS)), FINGER_ROWS, fontsize=8)
            panels.append((f"{side} hand: share of each finger's vertices in contact (max "
                           f"{share.max():.2f})", contact))
    if not panels:
        return "<p>Nothing to plot: no object.npz, hands.npz, markers.npz or contact.npz.</p>"
    fig = _figure(11, 1.8 * len(panels) + 0.6)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (title, draw) in zip(axes, panels):
        draw(ax)
        ax.set_title(title, fontsize=9, loc="left")
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlim(frames[0], frames[-1])
    axes[-1].set_xlabel("capture frame")
    fig.tight_layout()
    out = _png(fig)
    for title, draw in window:
        fig = _figure(11, 2.2)
        ax = fig.subplots()
        draw(ax)
        ax.set_title(title, fontsize=9, loc="left")
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
        ax.set_xlabel("capture frame")
        fig.tight_layout()
        out += _png(fig, title)
    return out


def still_rows(inp: _Inputs, n: int = STILLS) -> np.ndarray:
    """Up to n rows, spread over the capture, among those where the most entities are valid."""
    oks = [inp.track.valid] if inp.track is not None else []
    oks += [d.valid for d in inp.hand_tracks.values()]
    if not oks or inp.frames == 0:
        return np.zeros(0, int)
    score = np.sum(oks, axis=0)
    best = np.flatnonzero(score == score.max())
    if score.max() == 0:
        return np.zeros(0, int)
    return np.unique(best[np.linspace(0, len(best) - 1, min(n, len(best))).round().astype(int)])


def _stills(inp: _Inputs) -> str:
    from matplotlib.colors import ListedColormap

    from articap.pipelines.outputs.heatmaps import draw_mesh, principal_views
    from articap.pipelines.outputs.meshes import COLOURS, hand_vertices

    rows = still_rows(inp)
    if not len(rows):
        return "<p>No still: no fitted object or hand (or no valid frame).</p>"
    posed = []   # (entity index, (n, V, 3), faces)
    if inp.track is not None:
        for part, mesh in inp.track.obj.meshes.items():
            R, t = inp.track.part_pose(part)
            v = np.einsum("nij,vj->nvi", R[rows], np.asarray(mesh.vertices, dtype=np.float64)) + t[rows, None]
            posed.append((_ENTITIES.index(part), v, np.asarray(mesh.faces)))
    for side, d in inp.hand_tracks.items():
        posed.append((_ENTITIES.index(side), hand_vertices(d, rows), np.asarray(d.model.faces)))
    cmap = ListedColormap([COLOURS[e][:3] for e in _ENTITIES])
    scene = np.concatenate([v.reshape(-1, 3) for _, v, _ in posed])
    right, up = principal_views(scene[np.isfinite(scene).all(axis=1)])   # one view for every still
    right = right / np.linalg.norm(right)
    up = up - (up @ right) * right
    up = up / np.linalg.norm(up)              # as draw_mesh makes them, so the markers land on the meshes
    fig = _figure(3.0 * len(rows), 3.4)
    axes = fig.subplots(1, len(rows), squeeze=False)[0]
    for k, (ax, row) in enumerate(zip(axes, rows)):
        verts, faces, values, n = [], [], [], 0
        for code, v, f in posed:
            if np.isfinite(v[k]).all():
                verts.append(v[k])
                faces.append(f + n)
                values.append(np.full(len(v[k]), (code + 0.5) / len(_ENTITIES)))
                n += len(v[k])
        if verts:
            draw_mesh(ax, np.concatenate(verts), np.concatenate(faces), np.concatenate(values), right, up,
                      colormap=cmap)
        else:
            ax.set_axis_off()
        if inp.markers is not None:
            p = inp.markers["positions"][row]
            for mask, style in ((inp.markers["visible"][row], dict(c="k", s=7)),
                                (inp.markers["filled"][row], dict(facecolors="none", edgecolors="k", s=9, lw=0.6))):
                q = p[mask & np.isfinite(p).all(axis=1)]
                ax.scatter(q @ right, q @ up, zorder=3, **style)
        ax.set_title(f"frame {inp.first_frame + int(row)}", fontsize=9)
    fig.suptitle("fitted meshes (blue base, orange moving part, hands skin-coloured) with the markers: "
                 "dots seen, rings filled", fontsize=9)
    return _png(fig)


# -- the page --------------------------------------------------------------------------------------

def _section(inp: _Inputs, title: str, build) -> str:
    """A section; an ArticapError while building it becomes its text (the report still gets written)."""
    try:
        body = build(inp)
    except ArticapError as e:
        inp.missing.append(f"{title}: {e}")
        body = f"<p>{_e(title)} unavailable: {_e(e)}</p>"
    return f"<h2>{_e(title)}</h2>\n{body}"


def _heatmaps(inp: _Inputs) -> str:
    imgs = [_img((inp.folder / png).read_bytes(), png) for png in ("contact_hands.png", "contact_object.png")
            if (inp.folder / png).is_file()]
    return "\n".join(imgs) if imgs else "<p>No contact heatmap in this folder (run <code>articap contact</code>).</p>"


def _labelling(inp: _Inputs) -> str:
    """The label stage's report (labels.json): the totals, the parts found, a row per marker."""
    rep = _json(inp.folder / "labels.json")
    tot, T = rep.get("totals", {}), rep.get("frames", 0)
    head = (f"<p>{tot.get('labelled', 0)} samples labelled over {T} frames: {tot.get('kept', 0)} kept from the "
            f"capture's labels, {tot.get('swaps_fixed', 0)} swaps fixed, {tot.get('pieces_joined', 0)} pieces joined, "
            f"{tot.get('left_out', 0)} left out; " + ", ".join(f"{_e(p)} found in {n}/{T} frames"
                                                              for p, n in rep.get("parts", {}).items()) + ".</p>")
    rows = "".join(f"<tr><td>{_e(lab)}</td><td>{m['labelled']}</td><td>{m['kept']}</td><td>{m['swaps_fixed']}</td>"
                   f"<td>{m['pieces_joined']}</td><td>{_e(', '.join(f'{n} {w}' for w, n in m['left_out'].items()))}</td></tr>"
                   for lab, m in rep.get("markers", {}).items())
    return head + ("<table><tr><th>marker</th><th>labelled</th><th>kept</th><th>swaps fixed</th><th>pieces joined</th>"
                   f"<th>left out (why)</th></tr>{rows}</table>")


def report_html(seq_dir) -> str:
    """The report page of a solved-sequence folder (or of a Sequence opened already) as one HTML string
    (module docstring)."""
    from articap import __version__
    from articap.pipelines.files.sequence_folder import Sequence

    seq = seq_dir if isinstance(seq_dir, Sequence) else None
    folder = seq.folder if seq is not None else Path(seq_dir)
    if not folder.is_dir():
        raise ArticapError(f"{folder}: not a folder (a solved-sequence folder)")
    inp = _Inputs(folder, seq)
    body = [_section(inp, "Summary", _summary), _section(inp, "Warnings", _warnings),
            _section(inp, "Stage times", _stage_times),
            *([_section(inp, "Labelling", _labelling)] if (folder / "labels.json").is_file() else []),
            _marker_table(inp), *([_section(inp, "Body", _body)] if inp.body is not None else []),
            _section(inp, "Over time", _plots),
            _section(inp, "Contact heatmaps", _heatmaps), _section(inp, "Stills", _stills)]
    seq_name = (inp.manifest or {}).get("sequence") or inp.name
    missing = ""
    if inp.missing:
        missing = ('<div class="missing" id="missing"><b>Missing or unusable inputs</b><ul>'
                   + "".join(f"<li>{_e(m)}</li>" for m in inp.missing) + "</ul></div>")
    meta = f"folder {_e(folder)}" + (f" &middot; capture {_e(inp.source)}" if inp.source else "") + \
        f" &middot; articap {_e((inp.manifest or {}).get('articap', __version__))}"
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{_e(seq_name)}: QA report</title>'
            f"<style>{CSS}</style></head><body>\n<h1>{_e(seq_name)}</h1><p class=\"meta\">{meta}</p>\n{missing}\n"
            + "\n".join(body) + "\n</body></html>\n")


def write_report(seq_dir, path=None) -> Path:
    """Write the QA report of a solved-sequence folder (default seq_dir/report.html) atomically; -> its path."""
    from articap.capture.formats.atomic import write_text

    text = report_html(seq_dir)
    path = Path(getattr(seq_dir, "folder", seq_dir)) / REPORT_FILE if path is None else Path(path)
    write_text(path, text)
    return path

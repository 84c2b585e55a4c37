"""A subject: the hand model, the marker layout and (after stage I) the fitted shape and marker offsets.

The Subject is what subjects/<id>/subject.json holds; articap.pipelines.files.project reads (validates)
and writes (atomically) that file.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from articap.capture.layout import SIDES, rows_digest


@dataclass(frozen=True)
class Subject:
    """A parsed subject.json.

    path    : Path of the subject.json
    model   : "open" or {side: absolute path str or "open"}
    markers : {label: {"side", "vertex", "offset"}} (resolved from "layout" when given that way)
    shape   : {side: (S,) float array}, empty before stage I
    offsets : {label: (3,) float array} fitted rest-frame offsets, metres, empty before stage I
    fit_model : {side: model name (LBSModel.name)} the stage I fit belongs to; a side missing here
              (files written before it was recorded) was fitted with the subject's own model
    raw     : the JSON object as read (kept so that writing preserves "layout" and unknown keys)
    fit_layout : {side: layout_digest(side)} at stage I; a side missing here is not checked
    layout_model : the surface model a MoSh++ / SOMA "layout" file's vertex ids index ("mano", "smplx"),
              None for articap's own layouts
    fix_left_shapedirs : subject.json's "fix_left_shapedirs" (True / False: whether the left MANO model's
              shapedirs x rows are negated, see articap.solvers.model_files), None when absent (decided by
              comparing with the right model)
    body    : subject.json's "body" entry, None when the subject has no body markers: BodySpec
    """

    path: Path
    model: object
    markers: dict
    shape: dict = field(default_factory=dict)
    offsets: dict = field(default_factory=dict)
    raw: dict = field(default_factory=dict)
    fit_model: dict = field(default_factory=dict)
    layout_model: str | None = None
    fit_layout: dict = field(default_factory=dict)
    fix_left_shapedirs: bool | None = None
    body: "BodySpec | None" = None

    @property
    def folder(self) -> Path:
        return self.path.parent

    def has_fit(self, side: str) -> bool:
        return side in self.shape

    def fitted(self) -> dict:
        """{side: {"shape", "offsets"}} for articap.solvers.hand_fit.fit_hands."""
        out = {}
        for side in SIDES:
            if side in self.shape:
                labs = [lab for lab, m in self.markers.items() if m["side"] == side]
                out[side] = {"shape": self.shape[side], "offsets": {lab: self.offsets[lab] for lab in labs if lab in self.offsets}}
        return out

    def with_fit(self, side: str, shape: np.ndarray, offsets: dict, model_name: str | None = None) -> "Subject":
        """A copy with one side's stage I result (shape (S,), {label: (3,)} offsets) for model `model_name`."""
        sh = dict(self.shape)
        sh[side] = np.asarray(shape, float).copy()
        off = dict(self.offsets)
        off.update({lab: np.asarray(v, float).copy() for lab, v in offsets.items()})
        fm = dict(self.fit_model)
        if model_name is not None:
            fm[side] = str(model_name)
        else:
            fm.pop(side, None)
        fl = dict(self.fit_layout)
        fl[side] = self.layout_digest(side)
        return replace(self, shape=sh, offsets=off, fit_model=fm, fit_layout=fl)

    def layout_digest(self, side: str) -> str:
        """A short hash of one hand's markers (label, vertex, offset): a stage I fit is stale when it changes."""
        rows = sorted((lab, int(m["vertex"]), round(float(m["offset"]), 9)) for lab, m in self.markers.items()
                      if m["side"] == side)
        return rows_digest(rows)


@dataclass(frozen=True)
class BodySpec:
    """subject.json's "body": {"model": "open" or a SMPL-X .npz path, "markers": {label: {"vertex", "offset"}}}
    and, after stage I, "shape", "marker_offsets", "fit_model" and "fit_layout".

    model   : "open" or an absolute path str (resolved against the subject folder)
    markers : {label: {"vertex": int, "offset": metres along the rest normal}}
    shape   : (S,) float or None before stage I; offsets : {label: (3,) metres}
    fit_model, fit_layout : the model name and layout digest stage I was fitted for (None before it)
    """

    model: str
    markers: dict
    shape: np.ndarray | None = None
    offsets: dict = field(default_factory=dict)
    fit_model: str | None = None
    fit_layout: str | None = None

    def layout_digest(self) -> str:
        rows = sorted((lab, int(m["vertex"]), round(float(m["offset"]), 9)) for lab, m in self.markers.items())
        return rows_digest(rows)

    def with_fit(self, shape: np.ndarray, offsets: dict, model_name: str) -> "BodySpec":
        return replace(self, shape=np.asarray(shape, float).copy(),
                       offsets={lab: np.asarray(v, float).copy() for lab, v in offsets.items()},
                       fit_model=str(model_name), fit_layout=self.layout_digest())

    def has_fit(self, model_name: str) -> bool:
        """A stage I fit for this model and exactly this layout."""
        return self.shape is not None and self.fit_model == model_name and self.fit_layout == self.layout_digest()

"""Trajectories nobody labelled: the names capture systems give them (Vicon `*12`, Motive `Unlabeled 1234`,
Qualisys `Unnamed 3` or an empty label, read as M000..), and articap's own for anonymous points (`*0`, ...:
MCAP point clouds). A raw capture is one holding such columns; articap.pipelines.operations.label names them."""
from __future__ import annotations

import re

import numpy as np

ANONYMOUS = re.compile(r"^(\*\d+|unlabell?ed([ _-]?\d+)?|unnamed([ _-]?\d+)?|m\d{3,})$", re.IGNORECASE)


def anonymous_name(i: int) -> str:
    """articap's name for the i-th anonymous trajectory (Vicon's convention)."""
    return f"*{int(i)}"


def is_anonymous(label: str) -> bool:
    """A label of an unlabelled trajectory (a subject prefix `Sub:` before it is ignored)."""
    return bool(ANONYMOUS.match(str(label).split(":")[-1].strip()))


def anonymous_columns(stream) -> np.ndarray:
    """(n,) int column indices of the stream's anonymous trajectories seen at least once."""
    seen = stream.visible.any(axis=0)
    return np.array([i for i, s in enumerate(stream.labels) if seen[i] and is_anonymous(s)], int)

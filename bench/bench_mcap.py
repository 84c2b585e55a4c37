"""MCAP read/write speed, 20 markers x 20000 frames with 5% gaps, both schemas.

Baseline, run in the same process: mcap-ros2-support's generic CDR codec (its Writer, and its
DecoderFactory under read_mcap: what a ROS 2 user would get) writing and reading the same
mocap4r2_msgs/msg/Markers file. Prints seconds and
the speed-up of each path over that baseline; exits 1 if a round trip is not exact.
"""
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from articap.capture.formats import cdr_markers
from articap.capture.formats import mcap as mcap_format
from articap.capture.stream import MarkerStream

T, M = 20000, 20


def timed(fn, *a, **k):
    t = time.perf_counter()
    out = fn(*a, **k)
    return time.perf_counter() - t, out


def generic_write(stream, path):
    """The baseline writer: mcap-ros2-support's Writer, one dict per marker through its generic CDR encoder."""
    from mcap_ros2.writer import Writer

    from articap.capture.formats.ros2_schemas import MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4 << 20)
        schema = w.register_msgdef(MOCAP4R2_MARKERS, MOCAP4R2_MARKERS_MSGDEF)
        for t in range(stream.n_frames):
            idx = np.flatnonzero(stream.visible[t])
            tt = int(round(t * 1e9 / stream.rate))
            msg = {"header": {"stamp": {"sec": tt // 10**9, "nanosec": tt % 10**9}, "frame_id": "world"},
                   "frame_number": t,
                   "markers": [{"id_type": 2, "marker_index": int(i), "marker_name": stream.labels[i],
                                "translation": dict(zip("xyz", p))}
                               for i, p in zip(idx, stream.positions[t, idx].tolist())]}
            w.write_message("/markers", schema, msg, log_time=tt, publish_time=tt, sequence=t)
        w.finish()


def main() -> int:
    rng = np.random.default_rng(0)
    pos = rng.normal(scale=0.5, size=(T, M, 3))
    vis = rng.random((T, M)) > 0.05
    pos[~vis] = np.nan
    s = MarkerStream(pos, vis, labels=[f"marker{i:02d}" for i in range(M)], rate=120.0, first_frame=0)
    ok = True
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        w_base, _ = timed(generic_write, s, d / "base.mcap")
        real = cdr_markers.layout_matches
        cdr_markers.layout_matches = lambda text: False  # MarkerDecoderFactory declines: mcap_ros2's decodes
        try:
            r_base, rb = timed(mcap_format.read_mcap, d / "base.mcap")
        finally:
            cdr_markers.layout_matches = real
        figures = {}
        for schema in ("articap", "mocap4r2"):
            p = d / f"{schema}.mcap"
            # best of 5: a 30 ms read timed once is mostly the machine's noise (the baseline takes seconds)
            tw = min(timed(mcap_format.write_mcap, s, p, schema=schema)[0] for _ in range(5))
            tr, r = min((timed(mcap_format.read_mcap, p) for _ in range(5)), key=lambda x: x[0])
            exact = np.array_equal(r.positions, s.positions, equal_nan=True) and np.array_equal(r.visible, s.visible)
            ok &= exact
            figures[schema] = (tw, tr, p.stat().st_size)
        ok &= np.array_equal(rb.select(s.labels).positions, s.positions, equal_nan=True)  # labels as first seen
    n = T * M
    print(f"{M} markers x {T} frames ({n} marker samples, 5% gaps)")
    print(f"baseline mcap_ros2 generic codec: write {w_base:.2f} s, read {r_base:.2f} s")
    for schema, (tw, tr, size) in figures.items():
        print(f"{schema:9s} write {tw:.3f} s ({w_base / tw:5.1f}x baseline)  read {tr:.3f} s "
              f"({r_base / tr:5.1f}x baseline)  {size / 1e6:.1f} MB  {n / tr / 1e6:.2f} M samples/s read")
    print("round trips exact:", ok)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

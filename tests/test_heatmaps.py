"""Contact-frequency heatmaps: a real PNG whose hot pixels sit where the frequency is high."""
import numpy as np
import trimesh
from matplotlib.image import imread

from articap.pipelines.outputs.heatmaps import write_heatmap


def test_hot_half_is_drawn_hot(tmp_path):
    box = trimesh.creation.box((0.10, 0.06, 0.02)).subdivide().subdivide()
    v = np.asarray(box.vertices)
    freq = (v[:, 0] > 0.01).astype(float)   # the +x end always in contact, the rest never
    path = write_heatmap(tmp_path / "h.png", [("box", v, box.faces, freq)], "test")
    img = imread(path)[..., :3]
    assert img.shape[0] > 300 and img.shape[1] > 300
    img = img[:, : int(0.7 * img.shape[1])]   # the mesh column, not the colour bar
    hot = (img[..., 1] < 0.25) & (img[..., 0] > 0.3)        # the colour map's dark-red end
    pale = (img[..., 1] > 0.7) & (img[..., 2] > 0.45) & (img[..., 2] < 0.95)   # its pale-yellow start
    assert hot.sum() > 1000 and pale.sum() > 1000
    # 40 % of the box's length is hot; seen obliquely from two sides, about that share of its pixels
    assert 0.25 < hot.sum() / (hot.sum() + pale.sum()) < 0.55
    assert not list(tmp_path.glob("*.tmp*"))

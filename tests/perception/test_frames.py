import numpy as np
import pytest

from conventions.camera import Intrinsics
from conventions.frames import (
    Box,
    Dataset,
    DatasetWriter,
    Frame,
    depth_to_png16,
    png16_to_depth,
    write_subset,
)


def _frame(i: int) -> Frame:
    rng = np.random.default_rng(i)
    intr = Intrinsics.from_hfov(32, 24)
    depth = rng.uniform(1, 60, (24, 32)).astype(np.float32)
    return Frame(rgb=rng.integers(0, 255, (24, 32, 3), dtype=np.uint8), depth=depth, pose=np.eye(4),
                 intrinsics=intr, sparse_depth=np.where(rng.random((24, 32)) < 0.1, depth, 0).astype(np.float32),
                 instance=np.ones((24, 32), np.uint16), classes=np.ones((24, 32), np.uint8),
                 boxes=[Box(1, 2, 10, 12, 1, 1)], timestamp=float(i), viewpoint=(10.0, 0.1 * i, 0.2))


def test_depth_png_is_millimetres_and_clips_unrepresentable():
    d = np.array([[0.0, 1.2345, 70.0, np.nan]], np.float32)
    mm = depth_to_png16(d)
    assert mm.dtype == np.uint16
    assert mm[0, 0] == 0 and mm[0, 1] in (1234, 1235) and mm[0, 2] == 0 and mm[0, 3] == 0
    np.testing.assert_allclose(png16_to_depth(mm)[0, 1], 1.2345, atol=6e-4)


def test_dataset_roundtrip(tmp_path):
    intr = Intrinsics.from_hfov(32, 24)
    w = DatasetWriter(tmp_path / "ds", intr, scene={"name": "x"}, target={"center": [0, 0, 0]})
    frames = [_frame(i) for i in range(3)]
    for f in frames:
        w.add(f)
    ds = Dataset(tmp_path / "ds")
    assert len(ds) == 3 and ds.intrinsics == intr
    g = ds[2]
    np.testing.assert_array_equal(g.rgb, frames[2].rgb)
    np.testing.assert_allclose(g.depth, frames[2].depth, atol=6e-4)
    assert g.boxes[0].to_list() == frames[2].boxes[0].to_list()
    sub = Dataset(write_subset(ds, [0, 2], tmp_path / "sub"))
    assert len(sub) == 2 and sub[1].timestamp == 2.0


def test_not_a_dataset_names_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="meta.json"):
        Dataset(tmp_path)

import numpy as np

from conventions.frames import Dataset
from perception.data import FrameSet, collate, frame_targets, to_sample, write_synthetic


def test_flip_mirrors_boxes_and_frameset_batches(tmp_path):
    d = write_synthetic(tmp_path / "s", 3, seed=0)
    f = Dataset(d)[0]
    a, b = to_sample(f, "nearest"), to_sample(f, "nearest", flip=True)
    w = f.rgb.shape[1]
    assert np.allclose(b["target"]["boxes"][0, [0, 2]].numpy(), [w - a["target"]["boxes"][0, 2], w - a["target"]["boxes"][0, 0]])
    assert np.array_equal(b["rgb"].numpy(), a["rgb"].numpy()[:, :, ::-1])
    fs = FrameSet([d], flip=True, seed=1)
    batch = collate([fs[i] for i in range(3)])
    assert batch["rgb"].shape == (3, 3, 64, 96) and len(batch["targets"]) == 3
    boxes, labels = frame_targets(f)
    assert boxes.shape == (1, 4) and labels.tolist() == [1]

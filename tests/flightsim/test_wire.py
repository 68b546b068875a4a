import json

import numpy as np
import pytest

from conventions.camera import Intrinsics, look_at_pose
from conventions.frames import Frame
from conventions.wire import WireError, decode_frame, encode_frame


def _frame():
    rng = np.random.default_rng(0)
    sparse = np.zeros((24, 32), np.float32)
    sparse[rng.integers(0, 24, 20), rng.integers(0, 32, 20)] = rng.uniform(1, 60, 20).astype(np.float32)
    return Frame(rgb=rng.integers(0, 255, (24, 32, 3), dtype=np.uint8), depth=None, sparse_depth=sparse,
                 pose=look_at_pose(np.array([10.0, 0, 5]), np.zeros(3)), intrinsics=Intrinsics.from_hfov(32, 24),
                 timestamp=12.5)


def _parts(frame, meta=None):
    files, data = encode_frame(frame, meta)
    return files["rgb"][1], files.get("sparse_depth", (None, None))[1], data["meta"]


def test_round_trip_keeps_pixels_depth_pose_and_meta():
    f = _frame()
    rgb, depth, meta = _parts(f, {"lat_deg": 47.4, "lon_deg": 8.5, "mission_seq": 3, "gimbal_pitch_deg": float("nan")})
    m = json.loads(meta)
    assert m["mission_seq"] == 3 and m["gimbal_pitch_deg"] is None  # NaN travels as null, JSON stays valid
    g = decode_frame(rgb, depth, meta)
    assert np.array_equal(g.rgb, f.rgb)
    assert np.allclose(g.sparse_depth, f.sparse_depth, atol=6e-4)
    assert np.count_nonzero(g.sparse_depth) == np.count_nonzero(f.sparse_depth)
    assert np.allclose(g.pose, f.pose) and g.intrinsics == f.intrinsics and g.timestamp == 12.5


def test_sparse_depth_part_is_optional():
    f = _frame()
    f.sparse_depth = None
    rgb, depth, meta = _parts(f)
    assert depth is None and decode_frame(rgb, None, meta).sparse_depth is None


def _meta_with(**changes):
    m = json.loads(_parts(_frame())[2])
    for k, v in changes.items():
        if v is KeyError:
            m.pop(k)
        else:
            m[k] = v
    return json.dumps(m)


@pytest.mark.parametrize("meta,field", [
    ("{not json", "meta"),
    ("[1, 2]", "meta"),
    (_meta_with(pose=KeyError), "pose"),
    (_meta_with(timestamp="noon"), "timestamp"),
    (_meta_with(pose=[[1, 0, 0], [0, 1, 0]]), "pose"),
    (_meta_with(pose=(np.eye(4) * 2).tolist()), "pose"),
    (_meta_with(intrinsics={"fx": 1, "fy": 1, "cx": 1, "cy": 1, "width": 32}), "intrinsics.height"),
    (_meta_with(lat_deg=123.0), "lat_deg"),
])
def test_meta_errors_name_the_field(meta, field):
    rgb, depth, _ = _parts(_frame())
    with pytest.raises(WireError) as ei:
        decode_frame(rgb, depth, meta)
    assert ei.value.field == field and str(ei.value).startswith(field)


def test_image_errors_name_the_part():
    rgb, depth, meta = _parts(_frame())
    with pytest.raises(WireError, match="^rgb: not a decodable"):
        decode_frame(b"garbage", depth, meta)
    with pytest.raises(WireError, match="^sparse_depth: expected a 16-bit"):
        decode_frame(rgb, rgb, meta)  # an 8-bit colour PNG where the 16-bit depth belongs
    small = _frame()
    small.rgb = small.rgb[:12]
    with pytest.raises(WireError, match="^rgb: size 32x12 does not match intrinsics 32x24"):
        decode_frame(_parts(small)[0], depth, meta)

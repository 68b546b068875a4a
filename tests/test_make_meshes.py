"""scripts/make_meshes.py: the benchmark's five foreign meshes and the underside set, as the folder a
``--mesh DIR`` run flies."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import open3d as o3d

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("make_meshes", ROOT / "scripts" / "make_meshes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_each_set_writes_its_meshes_z_up_on_the_ground(tmp_path):
    mm = _script()
    for flag, names in (([], mm.MESHES), (["--undersides"], mm.UNDERSIDE_MESHES)):
        out = tmp_path / ("u" if flag else "m")
        subprocess.run([sys.executable, str(ROOT / "scripts" / "make_meshes.py"), *flag, str(out)], check=True,
                       capture_output=True)
        assert sorted(p.stem for p in out.glob("*.ply")) == sorted(names)
        for p in out.glob("*.ply"):
            m = o3d.io.read_triangle_mesh(str(p))
            v = np.asarray(m.vertices)
            assert len(m.triangles) > 0 and abs(v[:, 2].min()) < 1e-6 and v[:, 2].max() > 4.0
    # the underside shapes hold a face that looks down from above the ground: what they are for
    for name, make in mm.UNDERSIDE_MESHES.items():
        m = make()
        m.compute_triangle_normals()
        n = np.asarray(m.triangle_normals)
        z = np.asarray(m.vertices)[np.asarray(m.triangles)][:, :, 2].mean(axis=1)
        assert ((n[:, 2] < -0.9) & (z > 3.0)).any(), name

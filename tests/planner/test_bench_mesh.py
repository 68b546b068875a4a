"""`uavscan bench planner --mesh PATH --up y`: a user's mesh file, never seen in training, runs the same planners
and prints the same JSON as the built-in families; its up axis decides which way the building stands."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import trimesh
from typer.testing import CliRunner

from planner.benchmarks.planner import DEFAULT_PLANNERS, KEYS

OPTS = ("budget=6", "samples=600", "points=1000")


def _y_up_l_building(path: Path) -> Path:
    """An L of two wings, 9 m tall along +y (as glTF and most OBJ exporters write it), 14 × 15 m in plan (x, z),
    written by trimesh."""
    wing_a = trimesh.creation.box(extents=(14.0, 9.0, 5.0))
    wing_a.apply_translation((0.0, 4.5, 0.0))
    wing_b = trimesh.creation.box(extents=(5.0, 9.0, 10.0))
    wing_b.apply_translation((4.5, 4.5, 7.5))
    trimesh.util.concatenate([wing_a, wing_b]).export(path)
    return path


def _bench(args: list[str]) -> dict:
    from service.cli import app

    res = CliRunner().invoke(app, ["bench", "planner", "--quick", *args])
    assert res.exit_code == 0, res.output[-2000:]
    return json.loads(res.output.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def mesh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _y_up_l_building(tmp_path_factory.mktemp("mesh") / "l_wing.obj")


def test_a_y_up_mesh_runs_every_planner_with_the_families_contract(mesh: Path, tmp_path: Path) -> None:
    out = _bench(["--mesh", str(mesh), "--up", "y", "--artifacts", str(tmp_path),
                  *[a for kv in OPTS for a in ("--set", kv)]])
    assert out["scenes"] == ["l_wing"] and out["mode"] == "inspection"
    assert set(out["planners"]) == set(DEFAULT_PLANNERS)
    for name, m in out["planners"].items():
        assert set(KEYS) <= set(m) and {"auc", "coverage_at", "views_to_95", "path_to_95_m"} <= set(m), name
        assert 0.0 <= m["auc"] <= 1.0
    assert set(out["paired"]) == set(DEFAULT_PLANNERS) - {"sac"}
    assert out["planners"]["oracle"]["auc"] >= max(m["auc"] for m in out["planners"].values())
    # +y is up: the building stands 9 m tall on a 14 × 15 m plan (read as z-up it would be 15 m tall)
    size = out["meshes"]["l_wing"]["target_size_m"]
    assert out["meshes"]["l_wing"]["up"] == "y"
    assert size[2] == pytest.approx(9.0, abs=0.2)
    assert sorted(size[:2]) == pytest.approx([14.0, 15.0], abs=0.2)


def test_up_is_checked(mesh: Path) -> None:
    from service.cli import app

    res = CliRunner().invoke(app, ["bench", "planner", "--quick", "--mesh", str(mesh), "--up", "x"])
    assert res.exit_code != 0 and "--up" in res.output


def test_a_mesh_folder_is_its_mesh_files_in_name_order(tmp_path: Path) -> None:
    """``--mesh DIR`` flies every mesh file in DIR by name; a folder without one, or a path that is not there,
    is refused before the run, naming it."""
    from service.cli import app
    from service.commands.bench import mesh_files

    for name in ("b.ply", "a.obj", "notes.txt"):
        (tmp_path / name).write_text("")
    (tmp_path / "sub").mkdir()
    assert mesh_files([tmp_path]) == [tmp_path / "a.obj", tmp_path / "b.ply"]
    assert mesh_files([tmp_path / "b.ply", tmp_path]) == [tmp_path / "b.ply", tmp_path / "a.obj", tmp_path / "b.ply"]
    for bad, says in ((tmp_path / "sub", "no mesh file"), (tmp_path / "gone.ply", "not found")):
        with pytest.raises(FileNotFoundError, match=f"{says}.*{bad.name}"):
            mesh_files([bad])
        # the CLI's error panel elides a long path: its exit code says it was refused as a usage error
        res = CliRunner().invoke(app, ["bench", "planner", "--quick", "--mesh", str(bad),
                                       "--artifacts", str(tmp_path / "art")])
        assert res.exit_code == 2 and not (tmp_path / "art").exists()

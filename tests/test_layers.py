"""The one-way layers of docs/design.md and the import order inside the packages, checked by import-linter's
contracts in pyproject.toml (every import, those inside functions included): they hold on this tree, and a
forbidden import makes them fail."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("conventions", "flightsim", "perception", "planner", "service")
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(tree: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(tree)}  # the copy's packages shadow the editable install
    return subprocess.run([str(LINT), "--config", str(tree / "pyproject.toml"), "--no-cache"], cwd=tree,
                          env=env, capture_output=True, text=True, timeout=300)


def _copy(tmp_path: Path) -> Path:
    tree = tmp_path / "tree"
    ignore = shutil.ignore_patterns("__pycache__", "*.pt", "*.png", "static")
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tree / pkg, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    return tree


def test_layers_hold_on_this_tree():
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "broken" in r.stdout and " 0 broken" in r.stdout


def test_a_forbidden_import_inside_a_function_breaks_the_layers(tmp_path):
    tree = _copy(tmp_path)
    assert _lint(tree).returncode == 0
    tsdf = tree / "perception" / "tsdf.py"
    tsdf.write_text(tsdf.read_text() + "\n\ndef _sneaky():\n    from flightsim.scenes import load_scene\n"
                    "    return load_scene\n")
    r = _lint(tree)
    assert r.returncode != 0
    assert "perception never imports the simulator" in r.stdout and "BROKEN" in r.stdout
    assert "perception.tsdf -> flightsim.scenes" in r.stdout


def test_flightsim_may_not_reach_up_to_the_planner(tmp_path):
    tree = _copy(tmp_path)
    render = tree / "flightsim" / "render.py"
    render.write_text("import planner.bov  # noqa\n" + render.read_text())
    r = _lint(tree)
    assert r.returncode != 0 and "flightsim.render -> planner.bov" in r.stdout


def test_a_circle_inside_a_package_or_an_import_up_the_service_stack_breaks_the_contracts(tmp_path):
    tree = _copy(tmp_path)

    def add_lazy(rel: str, line: str) -> None:
        f = tree / rel
        f.write_text(f.read_text() + f"\n\ndef _sneaky():\n    {line}\n")

    add_lazy("service/exports/base.py", "from service.exports import colmap  # noqa")  # base <-> colmap
    add_lazy("service/records.py", "from service.store import add_event  # noqa")  # the bottom reaches up
    add_lazy("planner/planners/sac.py", "from planner.env import ViewPlanningEnv  # noqa")
    r = _lint(tree)
    assert r.returncode != 0
    out = " ".join(r.stdout.split())  # the report wraps long contract names
    assert "No cycles are allowed in service.exports" in out
    assert ("a mission's stack inside service is layered: the HTTP edge over the runner over the frame "
            "pipeline BROKEN") in out and "service.records -> service.store" in out
    assert "the flown planners never import the training environment BROKEN" in out
    assert "planner.planners.sac -> planner.env" in out

"""The docs are a product manual: README.md's figures table is generated from docs/results/*.json (stale = a
failure, as openapi/openapi.json), no development history in README.md, CHANGELOG.md or docs/*.md, lines a
reader can read, and every relative link resolves."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from service import figures_table
from service.figures_table import README, RESULTS, ROWS, current_readme, load

ROOT = Path(__file__).resolve().parent.parent
DOCS = [README, ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
MAX_LINE = 400
MAX_README_LINES = 160

# "session" in a database, HTTP or MAVLink sense is the software's own vocabulary, not its history
SESSION_ALLOWED = ("database session", "sqlalchemy session", "db.session", "http session", "mavlink session",
                   "session affinity")
HISTORY = [re.compile(p, re.IGNORECASE) for p in (r"\bissue #?\d+", r"\bfresh[- ]clone", r"\bcontended\b")]


def _lines():
    for path in DOCS:
        for n, line in enumerate(path.read_text().splitlines(), 1):
            yield path.relative_to(ROOT), n, line


def test_figures_table_is_current():
    assert current_readme() == README.read_text(), (
        "README.md's figures table is stale: run python -m service.figures_table")


def test_every_row_has_its_result_file():
    files = load()
    assert {stem for stem, _, _ in ROWS} <= set(files), "a row's docs/results/NAME.json is missing"
    for name, doc in files.items():
        assert doc.get("bench") and doc.get("commit") and doc.get("machine"), f"{name}.json: bench, commit, machine"
        assert isinstance(doc.get("result"), dict), f"{name}.json: result must be the benchmark's JSON object"


def test_record_wraps_a_raw_result_and_the_table_shows_it(tmp_path):
    raw = tmp_path / "log.txt"
    raw.write_text('progress line\n{"fps": 12.5, "sift_median": 400.0, "frames": 10}\n')
    path = figures_table.record("render", raw, "abc1234", "test machine", None, results=tmp_path / "results")
    assert path.name == "render.json"
    table = figures_table.table(tmp_path / "results")
    row = next(line for line in table.splitlines() if line.startswith("| `bench render`"))
    assert "12.5 fps" in row and "✘ fps" in row and "`abc1234` · test machine" in row


def test_the_demo_row_shows_the_spread_of_repeated_runs(tmp_path):
    def run(i: int, chamfer: float, view: float) -> Path:
        raw = tmp_path / f"demo{i}.log"
        raw.write_text("flying…\n" + json.dumps({
            "scene": "tavern", "planner": "nbv", "frames": 15, "chamfer_m": chamfer, "coverage": 0.7, "path_m": 200 + i,
            "baseline": {"planner": "structure_scan", "chamfer_m": 0.15, "coverage": 0.9},
            "view_coverage": {"nbv": view, "structure_scan": 0.25}}) + "\n")
        return raw

    figures_table.record("demo", run(0, 0.24, 0.57), "abc1234", "m", "uavscan demo --out out/demo",
                         results=tmp_path / "r", repeats=[run(1, 0.17, 0.68), run(2, 0.39, 0.56)])
    row = next(line for line in figures_table.table(tmp_path / "r").splitlines() if line.startswith("| `demo"))
    assert "3 runs: Chamfer **0.170–0.390 m**" in row and "path 200–202 m" in row
    assert "view coverage at the GSD nbv 0.56–0.68 vs structure_scan 0.25–0.25" in row
    figures_table.record("demo", run(0, 0.24, 0.57), "abc1234", "m", None, results=tmp_path / "one")
    one = figures_table.table(tmp_path / "one")
    assert "runs" not in one and "Chamfer **0.240 m**" in one and "nbv 0.57 vs structure_scan 0.25" in one


def test_the_completed_depth_row_compares_nbv_with_its_dense_run(tmp_path):
    results = tmp_path / "results"
    for name, auc in (("planner", 0.40), ("planner_inspection_completed", 0.36)):
        raw = tmp_path / f"{name}.txt"
        raw.write_text(json.dumps({"scenes": ["a#1", "b#2"], "planners": {"nbv": {"auc": auc}},
                                   "bars": {"nbv": {"decision_ms": 150.0}}}) + "\n")
        figures_table.record(name, raw, "abc1234", "test machine", f"uavscan bench {name}", results=results)
    row = next(line for line in figures_table.table(results).splitlines()
               if line.startswith("| `bench planner_inspection_completed`"))
    assert "0.90× its dense 0.400" in row and "| ✔ |" in row
    raw.write_text(json.dumps({"scenes": ["a#1"], "planners": {"nbv": {"auc": 0.30}}}) + "\n")
    figures_table.record("planner_inspection_completed", raw, "abc1234", "m", None, results=results)
    row = next(line for line in figures_table.table(results).splitlines() if "its dense" in line)
    assert "0.75× its dense" in row and "✘ ratio" in row


def test_readme_is_short():
    n = len(README.read_text().splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES})"


def test_no_line_too_long():
    long = [f"{p}:{n} ({len(line)} characters)" for p, n, line in _lines() if len(line) > MAX_LINE]
    assert not long, f"lines over {MAX_LINE} characters: {long}"


def test_no_development_session_narration():
    found = []
    for p, n, line in _lines():
        low = line.lower()
        for phrase in SESSION_ALLOWED:
            low = low.replace(phrase, "")
        if re.search(r"\bsessions?\b", low):
            found.append(f"{p}:{n}: {line.strip()[:120]}")
    assert not found, "'session' outside a database/HTTP/MAVLink sense:\n" + "\n".join(found)


def test_no_other_history_narration():
    found = [f"{p}:{n}: {line.strip()[:120]}" for p, n, line in _lines() if any(h.search(line) for h in HISTORY)]
    assert not found, "development history (issue numbers, 'fresh clone', 'contended'):\n" + "\n".join(found)


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path: Path):
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.DOTALL)
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text) + re.findall(r'<img src="([^"]+)"', text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        if not (path.parent / target.split("#")[0]).exists():
            broken.append(target)
    assert not broken, f"{path.relative_to(ROOT)}: links to missing files: {broken}"


def test_results_dir_is_where_the_generator_reads():
    assert RESULTS == ROOT / "docs" / "results"

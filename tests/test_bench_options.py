"""Typed `--set KEY=VALUE` options (conventions.bench.BenchOptions): every benchmark declares the keys it
reads, the CLI refuses an unknown key (listing the valid ones) or a bad value (naming the key) before anything
runs, `--help` / `--list-options` list the keys, and the declarations cannot drift from what the benchmark
modules read. The training commands' options are typed the same way (checked choices, named errors)."""

from __future__ import annotations

import ast
import dataclasses
import importlib
import re
import tempfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conventions.bench import BenchOptions, OptionError
from service.commands.bench import BENCHMARKS, options_class

ROOT = Path(__file__).resolve().parents[1]

# A benchmark function that hands its ``options`` whole to another module's function: that module reads them
# too. Every such hand-off in the benchmark modules must be listed here (test_every_handoff_is_known).
HANDED_TO: dict[str, list[str]] = {
    "service.benchmarks.simulated": ["perception.benchmarks.perception", "perception.benchmarks.fusion"],
    "service.benchmarks.service": ["service.benchmarks.service_scale"],
}
# the call that hands them over, per module: `perception_bench.run(…, options, …)`
HANDOFF_CALLS: dict[str, set[str]] = {
    "service.benchmarks.simulated": {"perception_bench.run", "fusion_bench.run"},
    "service.benchmarks.service": {"service_scale.run"},
}
# which of a hand-off module's targets a benchmark function reaches
TARGET_READERS: dict[str, list[str]] = {
    "service.benchmarks.simulated:perception": ["perception.benchmarks.perception"],
    "service.benchmarks.simulated:fusion": ["perception.benchmarks.fusion"],
}
# helpers that read given keys of the options they are handed
HELPER_KEYS: dict[str, set[str]] = {"scene_list": {"scenes"}, "gate_from_options": {"gate", "gate."}}


def _run(*args: str):
    from service.cli import app

    if args[:1] != ("bench",):
        return CliRunner().invoke(app, list(args))
    with tempfile.TemporaryDirectory() as art:  # a refused run may have made its artifacts folder: not the repo's
        return CliRunner().invoke(app, [*args, "--artifacts", art])


def _flat(text: str) -> str:
    """The CLI's output without the error panel's box and line wraps."""
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", text).split())


def _module_path(mod: str) -> Path:
    return ROOT / (mod.replace(".", "/") + ".py")


class _Reads(ast.NodeVisitor):
    """The ``--set`` keys a module reads from its ``options`` dict: ``options.get("k")``, ``options["k"]``,
    ``"k" in options``, the same with a loop variable over a tuple of names, and the helpers of HELPER_KEYS."""

    def __init__(self, tree: ast.Module) -> None:
        self.keys: set[str] = set()
        self.handoffs: set[str] = set()
        self.bool_tests: dict[str, set[str]] = {}  # key → the string literals its value is compared with
        self.local_functions = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
        self.loops: dict[str, set[str]] = {}
        for n in ast.walk(tree):
            gens = [(n.target, n.iter)] if isinstance(n, ast.For) else []
            gens += [(g.target, g.iter) for g in getattr(n, "generators", [])]
            for target, it in gens:
                if isinstance(target, ast.Name) and isinstance(it, ast.Tuple | ast.List):
                    names = {e.value for e in it.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)}
                    self.loops.setdefault(target.id, set()).update(names)
        self.visit(tree)

    def _key_of(self, node: ast.AST) -> set[str]:
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            return {node.value}
        if isinstance(node, ast.Name):
            return self.loops.get(node.id, set())
        return set()

    @staticmethod
    def _is_options(node: ast.AST) -> bool:
        return isinstance(node, ast.Name) and node.id == "options"

    def _read_key(self, node: ast.AST) -> str | None:
        """``k`` of ``options.get("k", …)`` / ``options["k"]``."""
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and self._is_options(node.func.value)
                and node.func.attr in ("get", "pop") and node.args):
            keys = self._key_of(node.args[0])
        elif isinstance(node, ast.Subscript) and self._is_options(node.value):
            keys = self._key_of(node.slice)
        else:
            return None
        return next(iter(keys)) if len(keys) == 1 else None

    def visit_Call(self, node: ast.Call) -> None:
        if isinstance(node.func, ast.Attribute) and self._is_options(node.func.value) and node.args:
            self.keys |= self._key_of(node.args[0])
        if any(self._is_options(a) for a in [*node.args, *(k.value for k in node.keywords)]):
            callee = ast.unparse(node.func)
            if callee in HELPER_KEYS:
                self.keys |= HELPER_KEYS[callee]
            elif callee not in self.local_functions:
                self.handoffs.add(callee)
        self.generic_visit(node)

    def visit_Subscript(self, node: ast.Subscript) -> None:
        if self._is_options(node.value):
            self.keys |= self._key_of(node.slice)
        self.generic_visit(node)

    def visit_Compare(self, node: ast.Compare) -> None:
        if (len(node.ops) == 1 and isinstance(node.ops[0], ast.In | ast.NotIn)
                and self._is_options(node.comparators[0])):
            self.keys |= self._key_of(node.left)
        key = self._read_key(node.left)
        if key is not None:
            lits = self.bool_tests.setdefault(key, set())
            for c in node.comparators:
                for e in c.elts if isinstance(c, ast.Tuple | ast.List | ast.Set) else [c]:
                    if isinstance(e, ast.Constant) and isinstance(e.value, str):
                        lits.add(e.value)
        self.generic_visit(node)


def _reads(mod: str) -> _Reads:
    return _Reads(ast.parse(_module_path(mod).read_text()))


def _readers(name: str) -> list[str]:
    """The modules that read benchmark ``name``'s options: its own, and those it hands them to."""
    target = BENCHMARKS[name][0]
    mod = target.split(":")[0]
    return [mod, *TARGET_READERS.get(target, HANDED_TO.get(mod, []))]


def _declared(cls: type[BenchOptions]) -> set[str]:
    return set(cls.specs()) | set(cls.PREFIXES)


# --- the CLI ------------------------------------------------------------------------------------------------


def test_unknown_key_exits_non_zero_naming_the_valid_keys() -> None:
    res = _run("bench", "planner", "--set", "bogus=1")
    text = _flat(res.output)
    assert res.exit_code != 0 and "bogus" in text, res.output
    assert "valid keys" in text
    for key in options_class("planner").valid_keys():
        assert key in text, key


@pytest.mark.parametrize(("sets", "says"), [
    (["predictor=inspection"], "set headroom=1"),
    (["headroom=1", "predictor=inspection"], "reads no gain predictor"),  # the shipped policy reads none
    (["headroom=1", "predictor=/no/such/policy"], "no policy.pt"),
])
def test_bench_setcover_refuses_a_predictor_it_cannot_weigh(sets: list[str], says: str) -> None:
    res = _run("bench", "setcover", "--quick", *[a for kv in sets for a in ("--set", kv)])
    assert res.exit_code != 0 and says in _flat(res.output), res.output


def test_a_misspelt_key_gets_a_suggestion() -> None:
    res = _run("bench", "planner", "--set", "budjet=6")
    assert res.exit_code != 0 and "did you mean budget" in _flat(res.output), res.output


def test_a_bad_value_names_the_key() -> None:
    res = _run("bench", "planner", "--set", "budget=many")
    text = _flat(res.output)
    assert res.exit_code != 0 and "budget=many" in text and "integer" in text, res.output
    res = _run("bench", "planner", "--set", "depth=sparse")
    text = _flat(res.output)
    assert res.exit_code != 0 and "depth=sparse" in text and "dense, completed" in text, res.output
    res = _run("bench", "flight", "--set", "wind=1,2")  # E,N,U: three numbers
    assert res.exit_code != 0 and "wind=1,2" in _flat(res.output), res.output


def test_a_prefix_family_is_checked_before_the_run() -> None:
    res = _run("bench", "fusion", "--set", "gate.no_such_field=1")
    assert res.exit_code != 0 and "no_such_field" in _flat(res.output), res.output


def test_list_options_and_help_list_the_keys() -> None:
    res = _run("bench", "planner", "--list-options")
    assert res.exit_code == 0, res.output
    for key in options_class("planner").specs():
        assert f"{key}=" in res.output, key
    assert "gate.FIELD=" in res.output and "ray=" in res.output
    res = _run("bench", "planner", "--help")
    assert res.exit_code == 0, res.output
    for key in options_class("planner").specs():
        assert f"{key}=" in res.output, key
    res = _run("bench", "--list-options")  # every benchmark's
    assert res.exit_code == 0, res.output
    for name in BENCHMARKS:
        assert f"{name}: {BENCHMARKS[name][1]}" in res.output, name
    res = _run("bench", "--help")  # every benchmark's keys, in short
    flat = _flat(res.output)
    for name in BENCHMARKS:
        assert f"{name}: {options_class(name).valid_keys()[0]}" in flat, name


def test_bench_service_replicas_is_declared_and_its_module_switch_documented() -> None:
    cls = options_class("service")
    assert "replicas" in cls.specs() and "service_scale" in cls.specs()["replicas"].help
    res = _run("bench", "service", "--help")
    flat = _flat(res.output)
    assert res.exit_code == 0 and "replicas=INT" in flat and "service_scale.py" in flat, res.output
    # the global `ray` would route no work of this bench: refused, not ignored
    res = _run("bench", "service", "--set", "ray=auto")
    assert res.exit_code != 0 and "global option" in _flat(res.output), res.output


# --- the declarations ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(BENCHMARKS))
def test_every_benchmark_declares_typed_options(name: str) -> None:
    cls = options_class(name)
    assert issubclass(cls, BenchOptions) and dataclasses.is_dataclass(cls)
    specs = cls.specs()
    for key, spec in specs.items():
        assert spec.help.strip(), f"{name}: {key} has no help"
        assert cls.describe()  # every key describes itself
    # nothing given → nothing passed: a run without --set sees the same options (and figures) as before
    assert cls.normalise({}) == {}
    for quick in (True, False):
        cls.parse({}, quick=quick)
    # each default written as the benchmark would be given it is accepted and kept
    for key, spec in specs.items():
        for value in (spec.default, spec.quick, spec.full):
            if value is None or not isinstance(value, spec.kind | tuple):
                continue
            text = spec.canonical(value)
            if spec.many and not value:
                continue
            assert cls.normalise({key: text}) == {key: text}, (name, key, text)


@pytest.mark.parametrize("name", list(BENCHMARKS))
def test_declared_keys_are_exactly_the_keys_the_benchmark_reads(name: str) -> None:
    cls = options_class(name)
    read: set[str] = set()
    declared = _declared(cls)
    for mod in _readers(name):
        r = _reads(mod)
        read |= r.keys
        if f"{cls.__name__}.parse" in r.handoffs:  # the typed parse reads every declared key
            read |= declared
    assert read - declared == set(), f"bench {name} reads undeclared keys (add them to {cls.__name__})"
    assert declared - read == set(), f"bench {name} declares keys no module reads ({cls.__name__})"


def test_every_handoff_is_known_and_every_reader_belongs_to_a_benchmark() -> None:
    readers = {m for name in BENCHMARKS for m in _readers(name)}
    for part in ("flightsim", "perception", "planner", "service"):
        for path in sorted((ROOT / part / "benchmarks").glob("*.py")):
            if path.name == "options.py":
                continue
            mod = f"{part}.benchmarks.{path.stem}"
            tree = ast.parse(path.read_text())
            if not any(isinstance(n, ast.FunctionDef) and {"quick", "meshes", "out_dir", "options"}
                       <= {a.arg for a in n.args.args} for n in ast.walk(tree)):
                continue  # no benchmark function: an `options` there is something else (a planner's kwargs)
            r = _Reads(tree)
            handoffs = {h for h in r.handoffs if not h.endswith("Options.parse")}  # its own typed options
            assert handoffs == HANDOFF_CALLS.get(mod, set()), (mod, r.handoffs)
            if r.keys:
                assert mod in readers, f"{mod} reads --set keys but no benchmark lists it"


@pytest.mark.parametrize("name", list(BENCHMARKS))
def test_booleans_reach_the_benchmark_in_a_spelling_it_understands(name: str) -> None:
    """The CLI hands a boolean on as 1/0: every direct comparison of one in the modules knows that spelling."""
    cls = options_class(name)
    bools = [k for k, s in cls.specs().items() if s.kind is bool]
    for mod in _readers(name):
        tests = _reads(mod).bool_tests
        for key in bools:
            if key in tests:
                assert tests[key] & {"0", "1"}, f"{mod}: {key} compared with {sorted(tests[key])}, not 0/1"
    for key in bools:
        assert cls.normalise({key: "off"}) == {key: "0"} and cls.normalise({key: "yes"}) == {key: "1"}


def test_option_errors_are_raised_by_the_library_too() -> None:
    cls = options_class("refine")
    with pytest.raises(OptionError, match="valid keys"):
        cls.normalise({"word": "50"})
    with pytest.raises(OptionError, match="words=ten"):
        cls.normalise({"words": "ten"})
    assert cls.parse({"words": "100", "centre": "yes"}, quick=True).words == 100
    assert cls.parse({}, quick=True).random_seeds == 2 and cls.parse({}, quick=False).random_seeds == 5


# --- the training commands ----------------------------------------------------------------------------------


def test_train_commands_have_typed_options_with_help() -> None:
    import typer

    from service.cli import app

    train = typer.main.get_command(app).commands["train"]
    assert {"policy", "perception", "voxel"} <= set(train.commands)
    for cname, cmd in train.commands.items():
        for p in cmd.params:
            if p.param_type_name == "option" and p.name != "help":
                assert (p.help or "").strip(), f"train {cname} {p.opts[0]} has no help"


def test_train_policy_choices_are_the_librarys() -> None:
    import planner.env as env
    from conventions.envelope import ENVELOPES
    from service.commands import train_policy as tp

    action_modes = getattr(env, "ACTION_MODES", None)
    if action_modes is None:
        action_modes = importlib.import_module("planner.policy.observation").ACTION_MODES
    assert [e.value for e in tp.Envelope] == list(ENVELOPES)
    from planner.policy.setcover_sb3 import REWARDS as SETCOVER_REWARDS

    assert [e.value for e in tp.Reward] == list(dict.fromkeys([*env.REWARDS, *SETCOVER_REWARDS]))
    assert [e.value for e in tp.Termination] == list(env.TERMINATIONS)
    assert [e.value for e in tp.ActionMode] == list(action_modes)
    from planner.setcover_env import STARTS

    assert [e.value for e in tp.Start] == list(STARTS)


@pytest.mark.parametrize(("args", "named"), [
    (["--reward", "bogus"], "--reward"),
    (["--reward", "auc"], "--reward"),  # the set-cover env's reward: the render env has no AUC weighting
    (["--env", "setcover", "--reward", "surface"], "--reward"),
    (["--snap", "1"], "--snap"),  # the render env has no grid to snap on
    (["--env", "setcover", "--snap", "9"], "--snap"),
    (["--start", "prior"], "--start"),  # the render env's episode starts its own way
    (["--env", "setcover", "--start", "near"], "--start"),
    (["--discovery-m", "12"], "--discovery-m"),  # the render env's frames are what it knows
    (["--env", "setcover", "--discovery-m", "0.5"], "--discovery-m"),
    (["--start-elevation", "45"], "--start-elevation"),  # the render env starts with the BoV views
    (["--env", "setcover", "--start-elevation", "85"], "--start-elevation"),  # above the band's 80°
    (["--env", "setcover", "--start", "prior", "--start-elevation", "45"], "--start-elevation"),
    (["--gain-predictor"], "--gain-predictor"),  # the render env has no true-gain maps to fit it on
    (["--gradient-steps", "2"], "--gradient-steps"),  # the render env keeps the thesis's update rate
    (["--env", "setcover", "--gradient-steps", "0"], "--gradient-steps"),
    (["--env", "setcover", "--checkpoint-every", "0"], "--checkpoint-every"),
    (["--envelope", "orbit"], "--envelope"),
    (["--variants", "1-x"], "--variants"),
    (["--render-size", "160"], "--render-size"),
    (["--steps", "many"], "--steps"),
])
def test_train_policy_refuses_a_bad_value_before_training(args: list[str], named: str, tmp_path: Path) -> None:
    res = _run("train", "policy", "--out", str(tmp_path / "p"), *args)
    assert res.exit_code != 0 and named in _flat(res.output), res.output
    assert not (tmp_path / "p").exists()  # nothing ran

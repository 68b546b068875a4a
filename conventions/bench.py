"""The benchmark contract's shared helpers (docs/design.md §Benchmarks: `uavscan bench NAME`): which scenes a
run covers, JSON-safe numbers, and the typed ``--set KEY=VALUE`` options every benchmark declares."""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Self


def scene_list(meshes: list[Path], options: dict[str, str], default: str) -> list[str]:
    """The scenes a bench runs on: ``--mesh`` files if given, else ``--set scenes=a,b``, else ``default``."""
    if meshes:
        return [str(m) for m in meshes]
    return [s.strip() for s in options.get("scenes", default).split(",") if s.strip()]


def scene_tag(scene: str) -> str:
    return Path(scene).stem if any(c in scene for c in "/.\\") else scene


def finite(x) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


# --- typed `--set KEY=VALUE` options ------------------------------------------------------------------------
# Each benchmark declares the keys it reads as a frozen dataclass deriving from BenchOptions, one field per key
# with its help in the field's metadata (see `option`). The CLI checks `--set` against it before anything runs,
# so a misspelt key or a bad value fails at once instead of being ignored or failing minutes into a run.

_BOOLS = {"1": True, "true": True, "yes": True, "on": True, "0": False, "false": False, "no": False, "off": False}
_UNSET: Any = object()  # "no quick/full default": None is a legitimate one

GLOBAL_OPTIONS: dict[str, str] = {
    "ray": "ADDRESS (HOST:PORT, ray://HOST:PORT, auto): the benchmark's process pool runs as Ray tasks on that "
           "cluster (service/benchmarks/ray_map.py); `ray_tasks` in the JSON counts them",
}


class OptionError(ValueError):
    """A ``--set`` key the benchmark does not read, or a value its type does not allow."""


def option(default: Any = None, help: str = "", *, choices: tuple[str, ...] | None = None,
           quick: Any = _UNSET, full: Any = _UNSET, length: int | None = None) -> Any:
    """A BenchOptions field. ``default`` None with ``quick``/``full`` given: the value depends on ``--quick``
    (the benchmark picks it; the help shows both). ``choices`` restricts a string (or each item of a list);
    ``length`` fixes a comma list's number of items."""
    return field(default=default, metadata={"help": help, "choices": choices, "quick": quick, "full": full,
                                            "length": length})


@dataclass(frozen=True)
class Prefix:
    """A family of keys ``PREFIX<name>=V`` handed whole to another parser (``gate.FIELD=V``); ``check`` gets
    the family's keys and raises ValueError on a bad one, so the CLI can refuse them before the run."""

    help: str
    check: Callable[[dict[str, str]], object] | None = None
    name: str = "NAME"  # what follows the prefix, as the help shows it


@dataclass(frozen=True)
class OptionSpec:
    """One declared key: its value type (``many``: a comma list of them) and what the help says."""

    key: str
    kind: type
    many: bool
    default: Any
    help: str
    choices: tuple[str, ...] | None = None
    quick: Any = _UNSET
    full: Any = _UNSET
    length: int | None = None

    def convert(self, text: str) -> Any:
        """The typed value of ``text``; OptionError names the key and what it allows."""
        text = str(text).strip()
        if not self.many:
            return self._one(text)
        items = tuple(self._one(s.strip()) for s in text.split(",") if s.strip())
        if self.length is not None and len(items) != self.length:
            raise OptionError(f"--set {self.key}={text}: expected {self.length} comma-separated "
                              f"{self._kind_name()} values, got {len(items)}")
        return items

    def canonical(self, value: Any) -> str:
        """The one spelling a benchmark's own parsing of the string understands (booleans as 1/0)."""
        if self.many:
            return ",".join(self._text(v) for v in value)
        return self._text(value)

    def metavar(self) -> str:
        one = ("|".join(self.choices) if self.choices else
               {bool: "0|1", int: "INT", float: "FLOAT", str: "STR"}[self.kind])
        if not self.many:
            return one
        return ",".join([one] * self.length) if self.length else f"{one},…"

    def default_text(self) -> str:
        if self.default is None and (self.quick is not _UNSET or self.full is not _UNSET):
            return f"quick {self._shown(self.quick)}, full {self._shown(self.full)}"
        return self._shown(self.default)

    def describe(self) -> str:
        if self.default is None and self.quick is _UNSET and self.full is _UNSET:
            return f"{self.key}={self.metavar()}: {self.help}"  # the help says what "not given" means
        return f"{self.key}={self.metavar()}: {self.help} (default: {self.default_text()})"

    def _shown(self, v: Any) -> str:
        if v is _UNSET or v is None:
            return "none"
        if isinstance(v, tuple):
            return ",".join(self._text(x) for x in v) or "empty"
        return self._text(v) if v != "" else "empty"

    def _kind_name(self) -> str:
        return {bool: "boolean", int: "integer", float: "number", str: "string"}[self.kind]

    def _one(self, s: str) -> Any:
        try:
            if self.kind is bool:
                return _BOOLS[s.lower()]
            if self.kind is int:
                return int(s)
            if self.kind is float:
                return float(s)
        except (KeyError, ValueError):
            allowed = "1/0, true/false, yes/no or on/off" if self.kind is bool else f"an {self._kind_name()}"
            allowed = "a number" if self.kind is float else allowed
            raise OptionError(f"--set {self.key}={s}: expected {allowed}") from None
        if self.choices is not None and s not in self.choices:
            raise OptionError(f"--set {self.key}={s}: expected one of {', '.join(self.choices)}")
        return s

    def _text(self, v: Any) -> str:
        if isinstance(v, bool):
            return "1" if v else "0"
        return repr(v) if isinstance(v, float) else str(v)


def _value_type(hint: Any) -> tuple[type, bool]:
    """(item type, is a comma list) of a field annotation: T, T | None, tuple[T, ...] (| None)."""
    if typing.get_origin(hint) in (types.UnionType, typing.Union):
        rest = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(rest) != 1:
            raise TypeError(f"an option is one type or None, not {hint!r}")
        hint = rest[0]
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        if len(args) != 2 or args[1] is not Ellipsis:
            raise TypeError(f"a list option is tuple[T, ...], not {hint!r}")
        item, many = args[0], True
    else:
        item, many = hint, False
    if item not in (bool, int, float, str):
        raise TypeError(f"unsupported option type {hint!r}")
    return item, many


class BenchOptions:
    """Base of a benchmark's options: subclasses are ``@dataclass(frozen=True)`` with one ``option(...)`` field
    per ``--set`` key. ``PREFIXES`` declares key families passed through to another parser; ``GLOBALS`` the
    keys of GLOBAL_OPTIONS that the CLI itself consumes for this benchmark."""

    PREFIXES: ClassVar[dict[str, Prefix]] = {}
    GLOBALS: ClassVar[tuple[str, ...]] = ("ray",)

    @classmethod
    def specs(cls) -> dict[str, OptionSpec]:
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"{cls.__name__} must be a dataclass")
        hints = typing.get_type_hints(cls)
        out: dict[str, OptionSpec] = {}
        for f in dataclasses.fields(cls):
            kind, many = _value_type(hints[f.name])
            md = f.metadata
            out[f.name] = OptionSpec(f.name, kind, many, f.default, md.get("help", ""), md.get("choices"),
                                     md.get("quick", _UNSET), md.get("full", _UNSET), md.get("length"))
        return out

    @classmethod
    def valid_keys(cls) -> list[str]:
        """Every key ``--set`` accepts: the declared ones, each prefix family (``gate.FIELD``), the globals."""
        return [*cls.specs(), *(f"{p}{fam.name}" for p, fam in cls.PREFIXES.items()), *cls.GLOBALS]

    @classmethod
    def normalise(cls, raw: Mapping[str, str]) -> dict[str, str]:
        """``raw`` checked and in canonical spelling: only the keys given (a benchmark tells "not given" from
        "given the default"), each value converted and written back as its benchmark parses it. Raises
        OptionError listing the valid keys for an unknown key, naming the key for a bad value."""
        specs = cls.specs()
        unknown = [k for k in raw if not (k in specs or k in cls.GLOBALS or cls._prefix_of(k))]
        if unknown:
            raise OptionError(cls.unknown_message(unknown))
        out: dict[str, str] = {}
        for key, text in raw.items():
            out[key] = specs[key].canonical(specs[key].convert(text)) if key in specs else str(text).strip()
        for prefix, family in cls.PREFIXES.items():
            sub = {k: v for k, v in out.items() if k.startswith(prefix)}
            if sub and family.check is not None:
                try:
                    family.check(sub)
                except ValueError as e:
                    raise OptionError(str(e)) from None
        return out

    @classmethod
    def parse(cls, raw: Mapping[str, str], quick: bool | None = None) -> Self:
        """The typed options of ``raw`` (prefix families and globals are not fields: read them from
        ``normalise``). With ``quick`` given, a None field that declares quick/full defaults gets its own."""
        values = cls.normalise(raw)
        kw: dict[str, Any] = {}
        for key, spec in cls.specs().items():
            if key in values:
                kw[key] = spec.convert(values[key])
            elif quick is not None and spec.default is None:
                pick = spec.quick if quick else spec.full
                if pick is not _UNSET:
                    kw[key] = pick
        return cls(**kw)

    @classmethod
    def unknown_message(cls, unknown: list[str]) -> str:
        keys = cls.valid_keys()
        hints = [m for k in unknown for m in difflib.get_close_matches(k, keys, n=1)]
        foreign = [k for k in unknown if k in GLOBAL_OPTIONS]  # taken by other benchmarks, not this one
        return (f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}"
                + (f" (did you mean {', '.join(hints)}?)" if hints else "")
                + (f" ({', '.join(foreign)}: a global option this benchmark does not take)" if foreign else "")
                + f"; valid keys: {', '.join(keys)}")

    @classmethod
    def describe(cls) -> list[str]:
        """One line per key for ``--list-options``."""
        lines = [s.describe() for s in cls.specs().values()]
        lines += [f"{p}{fam.name}=VALUE: {fam.help}" for p, fam in cls.PREFIXES.items()]
        lines += [f"{g}={GLOBAL_OPTIONS[g]}" for g in cls.GLOBALS]
        return lines

    @classmethod
    def _prefix_of(cls, key: str) -> str | None:
        return next((p for p in cls.PREFIXES if key.startswith(p) and len(key) > len(p)), None)

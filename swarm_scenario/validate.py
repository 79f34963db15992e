"""Turn a parsed TOML table into frozen config dataclasses, or say exactly what is wrong.

The schema (:mod:`swarm_scenario.schema`) declares each section as a frozen dataclass.
Every field carries its documentation, unit and bounds in ``dataclasses.field(metadata=...)``
built with :func:`spec`.  :func:`build` walks a TOML table against such a class and either
returns the instance or raises :class:`ScenarioError` listing *every* problem found, each
as ``file: key: reason``.

Rules:

- unknown keys are errors (with a "did you mean" hint);
- ``bool`` is never accepted where a number is expected, an ``int`` is accepted for a float;
- non-finite floats are rejected;
- ``Optional[X]`` fields are ``None`` when the key is absent (TOML has no null);
- tagged unions: a field annotated with a ``Union`` of dataclasses picks the member whose
  ``kind`` default equals the table's ``kind`` key;
- each dataclass may define ``_check(self) -> list[tuple[str, str]]`` for cross-field rules,
  returning ``(key, reason)`` pairs relative to its own section.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from typing import Any, Union, get_args, get_origin


class ScenarioError(ValueError):
    """A configuration file (or a trace named by one) is invalid.

    ``problems`` is a list of ``(file, key, reason)``; ``str()`` gives one line each.
    """

    def __init__(self, problems: list[tuple[str, str, str]]):
        self.problems = list(problems)
        super().__init__("\n".join(f"{f}: {k}: {r}" if k else f"{f}: {r}" for f, k, r in self.problems))


def spec(doc: str, *, unit: str | None = None, ge: float | None = None, gt: float | None = None,
         le: float | None = None, lt: float | None = None, choices: tuple | None = None,
         length: int | None = None) -> dict:
    """Metadata for a config field: its documentation, unit and the values it admits."""
    return {"doc": doc, "unit": unit, "ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices,
            "length": length}


_MISSING = object()


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if dataclasses.is_dataclass(tp):
        return "a table"
    origin = get_origin(tp)
    if origin is tuple:
        return f"a list of {_type_name(get_args(tp)[0])[2:]}s"
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp) if a is not type(None))
    return str(tp)


def _describe(value: Any) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    return repr(value)


def _kind_of_type(tp: Any) -> str:
    if get_origin(tp) is tuple:
        return "list"
    if dataclasses.is_dataclass(tp):
        return "table"
    return {bool: "bool", int: "number", float: "number", str: "str"}.get(tp, "other")


def _kind_of_value(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    return {list: "list", dict: "table", str: "str"}.get(type(value), "other")


class _Walker:
    def __init__(self, file: str):
        self.file = file
        self.problems: list[tuple[str, str, str]] = []

    def fail(self, key: str, reason: str) -> object:
        self.problems.append((self.file, key, reason))
        return _MISSING

    # -- scalar and container conversion -------------------------------------------------
    def convert(self, tp: Any, value: Any, key: str, meta: dict) -> Any:
        origin = get_origin(tp)
        if origin in (Union, types.UnionType):
            members = [a for a in get_args(tp) if a is not type(None)]
            if all(dataclasses.is_dataclass(a) for a in members) and len(members) > 1:
                return self.tagged(members, value, key)
            # scalar-or-list unions (e.g. float | tuple[float, ...]): the member of the value's kind
            # gives the specific error; otherwise try each in order
            same_kind = [a for a in members if _kind_of_type(a) == _kind_of_value(value)]
            if len(same_kind) == 1:
                return self.convert(same_kind[0], value, key, meta)
            for member in members:
                probe = _Walker(self.file)
                out = probe.convert(member, value, key, meta)
                if not probe.problems:
                    return out
            if len(members) == 1:
                return self.convert(members[0], value, key, meta)
            return self.fail(key, f"expected {_type_name(tp)}, got {_describe(value)}")
        if dataclasses.is_dataclass(tp):
            if not isinstance(value, dict):
                return self.fail(key, f"expected a table, got {_describe(value)}")
            return self.section(tp, value, key)
        if origin is tuple:
            if not isinstance(value, list):
                return self.fail(key, f"expected {_type_name(tp)}, got {_describe(value)}")
            item_tp = get_args(tp)[0]
            if meta.get("length") is not None and len(value) != meta["length"]:
                return self.fail(key, f"expected {meta['length']} entries, got {len(value)}")
            if len(value) == 0:
                return self.fail(key, "expected a non-empty list")
            items = []
            for i, v in enumerate(value):
                out = self.convert(item_tp, v, f"{key}[{i}]", {**meta, "length": None})
                items.append(out)
            if any(x is _MISSING for x in items):
                return _MISSING
            return tuple(items)
        if tp is bool:
            if not isinstance(value, bool):
                return self.fail(key, f"expected true or false, got {_describe(value)}")
            return value
        if tp is int:
            if isinstance(value, bool) or not isinstance(value, int):
                return self.fail(key, f"expected an integer, got {_describe(value)}")
            return self.bounded(value, key, meta)
        if tp is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return self.fail(key, f"expected a number, got {_describe(value)}")
            value = float(value)
            if not math.isfinite(value):
                return self.fail(key, f"expected a finite number, got {value}")
            return self.bounded(value, key, meta)
        if tp is str:
            if not isinstance(value, str):
                return self.fail(key, f"expected a string, got {_describe(value)}")
            choices = meta.get("choices")
            if choices and value not in choices:
                hint = difflib.get_close_matches(value, choices, n=1)
                extra = f" (did you mean {hint[0]!r}?)" if hint else ""
                return self.fail(key, f"{value!r} is not one of {', '.join(map(repr, choices))}{extra}")
            if not value and choices is None:
                return self.fail(key, "expected a non-empty string")
            return value
        raise TypeError(f"schema uses unsupported type {tp!r} at {key}")

    def bounded(self, value, key: str, meta: dict):
        checks = [("ge", lambda a, b: a >= b, ">="), ("gt", lambda a, b: a > b, ">"),
                  ("le", lambda a, b: a <= b, "<="), ("lt", lambda a, b: a < b, "<")]
        for name, ok, sym in checks:
            bound = meta.get(name)
            if bound is not None and not ok(value, bound):
                unit = f" {meta['unit']}" if meta.get("unit") else ""
                return self.fail(key, f"must be {sym} {_num(bound)}{unit}, got {_num(value)}")
        choices = meta.get("choices")
        if choices and value not in choices:
            return self.fail(key, f"{value} is not one of {', '.join(map(str, choices))}")
        return value

    # -- tables ----------------------------------------------------------------------------
    def tagged(self, members: list, value: Any, key: str):
        if not isinstance(value, dict):
            return self.fail(key, f"expected a table with a 'kind' key, got {_describe(value)}")
        kinds = {m.__dataclass_fields__["kind"].default: m for m in members}
        kind = value.get("kind", _MISSING)
        if kind is _MISSING:
            return self.fail(f"{key}.kind", f"missing; one of {', '.join(map(repr, kinds))}")
        if kind not in kinds:
            hint = difflib.get_close_matches(str(kind), list(kinds), n=1)
            extra = f" (did you mean {hint[0]!r}?)" if hint else ""
            return self.fail(f"{key}.kind", f"{kind!r} is not one of {', '.join(map(repr, kinds))}{extra}")
        return self.section(kinds[kind], value, key)

    def section(self, cls: type, table: dict, prefix: str):
        hints = typing.get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
        kwargs: dict[str, Any] = {}
        before = len(self.problems)
        for name in table:
            if name not in fields:
                hint = difflib.get_close_matches(name, list(fields), n=1)
                extra = f" (did you mean {hint[0]!r}?)" if hint else ""
                where = f"[{prefix}]" if prefix else "the top level"
                allowed = ", ".join(sorted(fields))
                self.fail(_join(prefix, name), f"unknown key in {where}{extra}; allowed: {allowed}")
        for name, f in fields.items():
            key = _join(prefix, name)
            meta = dict(f.metadata) if f.metadata else {}
            if name in table:
                out = self.convert(hints[name], table[name], key, meta)
                if out is not _MISSING:
                    kwargs[name] = out
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                self.fail(key, "required key is missing")
        if len(self.problems) != before:
            return _MISSING
        try:
            obj = cls(**kwargs)
        except (TypeError, ValueError) as exc:  # pragma: no cover - schema bug guard
            return self.fail(prefix, str(exc))
        check = getattr(obj, "_check", None)
        if check is not None:
            for sub, reason in check():
                self.fail(_join(prefix, sub), reason)
            if len(self.problems) != before:
                return _MISSING
        return obj


def _num(v) -> str:
    """Integers exactly (1000000000, not 1e+09), floats short."""
    return str(v) if isinstance(v, int) else f"{v:g}"


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def build(cls: type, table: dict, file: str):
    """Validate ``table`` against dataclass ``cls``; raise :class:`ScenarioError` on any problem."""
    walker = _Walker(file)
    out = walker.section(cls, table, "")
    if walker.problems:
        raise ScenarioError(walker.problems)
    return out


def field_docs(cls: type, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """``(key, type, default, doc)`` rows for every field, recursing into sections (for docs)."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = _join(prefix, f.name)
        tp = hints[f.name]
        members = [a for a in get_args(tp) if a is not type(None)] if get_origin(tp) in (Union, types.UnionType) else [tp]
        if len(members) == 1 and dataclasses.is_dataclass(members[0]):
            rows.extend(field_docs(members[0], key))
            continue
        if get_origin(tp) is tuple and dataclasses.is_dataclass(get_args(tp)[0]):  # an array of tables
            rows.extend(field_docs(get_args(tp)[0], f"{key}[]"))
            continue
        if all(dataclasses.is_dataclass(m) for m in members):
            for m in members:
                rows.extend(field_docs(m, f"{key}<{m.__dataclass_fields__['kind'].default}>"))
            continue
        meta = f.metadata or {}
        if f.default is not dataclasses.MISSING:
            default = "unset" if f.default is None else repr(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            default = "(table)"
        else:
            default = "required"
        doc = meta.get("doc", "")
        if meta.get("unit"):
            doc += f" [{meta['unit']}]"
        rows.append((key, _type_name(tp), default, doc))
    return rows

"""Read scenario and sweep files (TOML) into validated schema objects; write them back."""
from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import os
import tomllib
from pathlib import Path
from typing import Any, Iterable

from .files import LIMITS, NotReadable, read_limited
from .schema import Scenario, SweepFile, TradeoffFile
from .schema.units import USER_POLICY
from .user_policy import find_class
from .validate import ScenarioError, build
from .signing_key import key_file_problems
from .zenoh_files import FILE_KEYS, zenoh_file_problems


def parse_overrides(items: Iterable[str], source: str = "--set") -> dict:
    """Turn ``["swarm.followers=8", "leader.policy=paper"]`` into a nested dict.

    Values are read as TOML values (numbers, booleans, lists, quoted strings); anything that
    is not valid TOML is taken as a bare string.  The bare word ``unset`` removes the key
    (back to the schema default, e.g. no average power budget).
    """
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ScenarioError([(source, item, "expected key=value")])
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key or any(not part for part in key.split(".")):
            raise ScenarioError([(source, item, "empty key")])
        if raw.strip() == "unset":
            set_dotted(out, key, UNSET)
            continue
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        set_dotted(out, key, value)
    return out


def set_dotted(table: dict, key: str, value: Any) -> None:
    """Set ``table["a"]["b"]["c"] = value`` for ``key = "a.b.c"``, creating tables on the way."""
    parts = key.split(".")
    node = table
    for part in parts[:-1]:
        nxt = node.get(part)
        if not isinstance(nxt, dict):
            nxt = {}
            node[part] = nxt
        node = nxt
    node[parts[-1]] = value


class _Unset:
    def __repr__(self) -> str:
        return "unset"


#: Marks a key to remove in :func:`merge` (``--set key=unset``).
UNSET = _Unset()


def merge(base: dict, extra: dict) -> dict:
    """Deep-merge ``extra`` into a copy of ``base`` (tables merge, other values replace, UNSET removes)."""
    out = dict(base)
    for k, v in extra.items():
        if v is UNSET:
            out.pop(k, None)
        elif isinstance(v, dict):  # (into a new table too: an UNSET there removes nothing and is dropped)
            out[k] = merge(out[k] if isinstance(out.get(k), dict) else {}, v)
        else:
            out[k] = v
    return out


def read_toml(path: str | os.PathLike) -> dict:
    """Parse a TOML file; a file that is not a regular one or is too large (``files.LIMITS``), syntax errors, non-UTF-8
    text and empty files become :class:`ScenarioError`.  A UTF-8 byte order mark (some Windows editors write one)
    is skipped."""
    p = Path(path)
    try:
        data = read_limited(p, LIMITS["toml"], "a TOML file")
    except NotReadable as exc:
        raise ScenarioError([(str(p), "", str(exc))]) from None
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        hint = "; it looks like UTF-16: save it as UTF-8" if data[:2] in (b"\xff\xfe", b"\xfe\xff") else ""
        line = data[:exc.start].count(b"\n") + 1
        raise ScenarioError([(str(p), "", f"not UTF-8 text: {exc.reason} at byte {exc.start} (line {line}){hint}")]) \
            from None
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([(str(p), "", f"not valid TOML: {exc}")]) from None
    if not table:
        raise ScenarioError([(str(p), "", "no keys at all (empty, or only comments): every key has a default, but an "
                                          "empty file is taken for a mistake; write at least one section")])
    return table


def _resolve_trace(obj, path: Path):
    """Make the scenario's file references (replay.trace, swarm.matrices, the [zenoh] files, signing.key_file,
    leader.user.path) absolute, relative to its file; reject [zenoh] files and key files that are missing or of the
    wrong kind, and a user policy (``leader.policy = "user"``) whose class cannot be found or is not a policy."""
    def absolute(ref: str) -> str:
        return ref if os.path.isabs(ref) else str((path.parent / ref).resolve())

    if obj.replay.trace is not None:
        obj = dataclasses.replace(obj, replay=dataclasses.replace(obj.replay, trace=absolute(obj.replay.trace)))
    if obj.swarm.matrices is not None:
        obj = dataclasses.replace(obj, swarm=dataclasses.replace(obj.swarm, matrices=absolute(obj.swarm.matrices)))
    files = {k: absolute(getattr(obj.zenoh, k)) for k in FILE_KEYS if getattr(obj.zenoh, k) is not None}
    if files:
        obj = dataclasses.replace(obj, zenoh=dataclasses.replace(obj.zenoh, **files))
        problems = zenoh_file_problems(obj.zenoh, str(path))
        if problems:
            raise ScenarioError(problems)
    user = obj.leader.user
    if user.path is not None:
        user = dataclasses.replace(user, path=absolute(user.path))
        obj = dataclasses.replace(obj, leader=dataclasses.replace(obj.leader, user=user))
    if obj.leader.policy == USER_POLICY:
        find_class(user.object, user.path, str(path))
    if obj.signing.key_file is not None:
        obj = dataclasses.replace(obj, signing=dataclasses.replace(obj.signing, key_file=absolute(obj.signing.key_file)))
        problems = key_file_problems(obj.signing, str(path))
        if problems:
            raise ScenarioError(problems)
    return obj


def load_scenario(path: str | os.PathLike, overrides: Iterable[str] = (), extra: dict | None = None) -> Scenario:
    """Load and validate a scenario file, with ``key=value`` overrides applied first.

    A sweep file is a scenario too: its base point (the file without its ``[sweep]`` section,
    which is still validated).  A problem with a key an override set names the override
    (``--set swarm.followers=0: swarm.followers: must be >= 1``), not the file.  ``extra``: a nested table
    merged over the file before the overrides (the research API's keyword sections); its problems name it as
    ``keyword SECTION``.
    """
    p = Path(path)
    return _build_scenario(read_toml(p), str(p), p, list(overrides), extra)


def scenario_from(table: dict, source: str = "<dict>", overrides: Iterable[str] = (), extra: dict | None = None,
                  base_dir: str | os.PathLike | None = None) -> Scenario:
    """Validate an in-memory table as :func:`load_scenario` validates a file: ``extra`` and ``overrides`` merged
    over it and named in problems, file references (traces, matrices, key files) relative to ``base_dir``
    (default: the working directory), a ``[sweep]`` or ``[tradeoff]`` table's base point."""
    where = Path(base_dir) if base_dir is not None else Path.cwd()
    return _build_scenario(copy.deepcopy(table), source, where / "<table>", list(overrides), extra)


def _build_scenario(table: dict, source: str, p: Path, overrides: list[str], extra: dict | None) -> Scenario:
    table = merge(merge(table, extra or {}), parse_overrides(overrides))
    labels = {item.split("=", 1)[0].strip(): f"--set {item}" for item in overrides if "=" in item}
    for key in _leaf_keys(extra or {}):  # (an override of the same key wins, and names the problem)
        labels.setdefault(key, f"keyword {key.split('.')[0]}")
    with _naming(labels):
        for section, cls in (("sweep", SweepFile), ("tradeoff", TradeoffFile)):
            if section in table:
                if section == "sweep" and "tradeoff" in table:
                    raise ScenarioError([(source, "tradeoff", "a file has [sweep] or [tradeoff], not both")])
                whole = build(cls, table, source)
                base = Scenario(**{f.name: getattr(whole, f.name) for f in dataclasses.fields(Scenario)})
                return _resolve_trace(base, p)
        return _resolve_trace(build(Scenario, table, source), p)


def _leaf_keys(table: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        out += _leaf_keys(v, key) if isinstance(v, dict) and v else [key]
    return out


@contextlib.contextmanager
def _naming_overrides(items: list[str], source: str = "--set"):
    """Re-attribute the problems of keys that ``items`` (``key=value`` overrides) set: to ``--set key=value``."""
    with _naming({item.split("=", 1)[0].strip(): f"{source} {item}" for item in items if "=" in item}):
        yield


@contextlib.contextmanager
def _naming(labels: dict[str, str]):
    """Re-attribute the problems of the keys of ``labels`` (or below them) to their label."""
    try:
        yield
    except ScenarioError as exc:
        def origin(file: str, key: str) -> str:
            for k, label in labels.items():
                if key == k or key.startswith((k + ".", k + "[")):
                    return label
            return file

        raise ScenarioError([(origin(f, k), k, r) for f, k, r in exc.problems]) from None


def is_sweep_file(path: str | os.PathLike) -> bool:
    """Whether a (readable) TOML file has a ``[sweep]`` or a ``[tradeoff]`` section."""
    return file_kind(path) != "scenario"


def file_kind(path: str | os.PathLike) -> str:
    """``'sweep'``, ``'tradeoff'`` or ``'scenario'``: which section a (readable) TOML file has."""
    table = read_toml(path)
    return "sweep" if "sweep" in table else "tradeoff" if "tradeoff" in table else "scenario"


def load_sweep(path: str | os.PathLike, overrides: Iterable[str] = ()) -> tuple[SweepFile, dict]:
    """Load a sweep file; returns the validated object and the raw base table (without [sweep])."""
    p = Path(path)
    table = read_toml(p)
    if "sweep" not in table:
        raise ScenarioError([(str(p), "sweep", "missing [sweep] section; run a scenario with `swarm run`")])
    overrides = list(overrides)
    table = merge(table, parse_overrides(overrides))
    with _naming_overrides(overrides):
        sweep = _resolve_trace(build(SweepFile, table, str(p)), p)
    base = {k: v for k, v in table.items() if k != "sweep"}
    return sweep, base


def load_tradeoff(path: str | os.PathLike, overrides: Iterable[str] = ()) -> tuple[TradeoffFile, dict]:
    """Load a trade-off file; returns the validated object and the raw base table (without [tradeoff])."""
    p = Path(path)
    table = read_toml(p)
    if "tradeoff" not in table:
        raise ScenarioError([(str(p), "tradeoff", "missing [tradeoff] section")])
    if "sweep" in table:
        raise ScenarioError([(str(p), "tradeoff", "a file has [sweep] or [tradeoff], not both")])
    overrides = list(overrides)
    table = merge(table, parse_overrides(overrides))
    with _naming_overrides(overrides):
        whole = _resolve_trace(build(TradeoffFile, table, str(p)), p)
    base = {k: v for k, v in table.items() if k != "tradeoff"}
    return whole, base


def scenario_from_table(table: dict, source: str) -> Scenario:
    """Validate an in-memory table (e.g. one point of a sweep)."""
    return build(Scenario, table, source)


def to_table(obj) -> dict:
    """A schema object as a plain nested dict of TOML-able values (``None`` fields dropped)."""
    out: dict = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if v is None:
            continue
        if dataclasses.is_dataclass(v):
            out[f.name] = to_table(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v) or math.isinf(v):
            raise ValueError(f"cannot write non-finite {v} to TOML")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(table: dict) -> str:
    """Write a nested dict of scalars, lists and tables as TOML text."""
    lines: list[str] = []

    def emit(node: dict, prefix: str) -> None:
        scalars = [(k, v) for k, v in node.items() if not isinstance(v, dict)]
        tables = [(k, v) for k, v in node.items() if isinstance(v, dict)]
        if prefix and (scalars or not tables):
            lines.append(f"[{prefix}]")
        for k, v in scalars:
            lines.append(f"{k} = {_toml_value(v)}")
        if scalars:
            lines.append("")
        for k, v in tables:
            emit(v, f"{prefix}.{k}" if prefix else k)

    emit(table, "")
    return "\n".join(lines).rstrip() + "\n"

"""The trace file: every random draw of a run, in one ``.npz`` (format in ``docs/traces.md``).

A trace holds raw draws (standard normals and uniforms) plus the initial state and target; the
scenario's scale knobs (noise variances, pilot power, A scaling) are applied to them by the
same code in a live run and in a replay, so a replay reproduces the run bit for bit.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from .files import NotReadable, atomic_open, open_npz
from .draws import SLOT_STREAMS, ArrayDraws, ModelDraws, slot_shape
from .schema import STATE_DIM
from .validate import ScenarioError

FORMAT = "swarm-trace"
VERSION = 1


@dataclass(frozen=True)
class Trace:
    """A loaded, validated trace."""

    path: str
    meta: dict
    model: ModelDraws
    slot_arrays: dict[str, np.ndarray]

    @property
    def followers(self) -> int:
        return self.model.a_raw.shape[0]

    @property
    def n_t(self) -> int:
        return self.slot_arrays["fading"].shape[-1]

    @property
    def slots(self) -> int:
        return self.slot_arrays["fading"].shape[0]

    def draws(self) -> ArrayDraws:
        return ArrayDraws(self.model, self.slot_arrays)


def write_trace(path: str | os.PathLike, model: ModelDraws, x0: np.ndarray, r0: np.ndarray,
                slot_arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write a trace atomically (temporary file in the same folder, then rename)."""
    full_meta = {"format": FORMAT, "version": VERSION, **meta}
    arrays = {
        "meta_json": np.array(json.dumps(full_meta, sort_keys=True)),
        "a_raw": np.ascontiguousarray(model.a_raw, dtype=np.float64),
        "b_raw": np.ascontiguousarray(model.b_raw, dtype=np.float64),
        "x0": np.ascontiguousarray(x0, dtype=np.float64),
        "r0": np.ascontiguousarray(r0, dtype=np.float64),
    }
    for name in SLOT_STREAMS:
        arrays[name] = np.ascontiguousarray(slot_arrays[name], dtype=np.float64)
    with atomic_open(path) as fh:
        np.savez(fh, **arrays)


def read_trace(path: str | os.PathLike) -> Trace:
    """Load and validate a trace; any defect raises :class:`ScenarioError` naming the array."""
    p = str(path)

    def bad(key: str, reason: str):
        return ScenarioError([(p, key, reason)])

    try:
        npz = open_npz(p, ".npz trace")
    except NotReadable as exc:
        reason = str(exc)
        raise bad("", "trace file not found" if reason == "file not found" else reason) from None
    with npz:
        try:
            names = set(npz.files)
        except Exception as exc:  # corrupted central directory
            raise bad("", f"not a readable .npz trace ({exc})") from None
        required = {"meta_json", "a_raw", "b_raw", "x0", "r0", *SLOT_STREAMS}
        missing = sorted(required - names)
        if missing:
            raise bad(missing[0], f"array missing from trace (missing: {', '.join(missing)})")
        extra = sorted(names - required)
        if extra:
            raise bad(extra[0], "unknown array in trace")
        arrays = {}
        for name in sorted(required):
            try:
                arrays[name] = npz[name]
            except Exception as exc:  # truncated or corrupted member
                raise bad(name, f"cannot be read ({type(exc).__name__}: {exc})") from None
    try:
        meta = json.loads(str(arrays["meta_json"][()]))
    except (ValueError, TypeError) as exc:
        raise bad("meta_json", f"not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise bad("meta_json", f"format is not {FORMAT!r}")
    if meta.get("version") != VERSION:
        raise bad("meta_json", f"version {meta.get('version')!r} is not supported (expected {VERSION})")

    a_raw = arrays["a_raw"]
    if a_raw.ndim != 3 or a_raw.shape[1:] != (STATE_DIM, STATE_DIM) or a_raw.shape[0] < 1:
        raise bad("a_raw", f"expected shape (M, 9, 9), got {a_raw.shape}")
    m = a_raw.shape[0]
    fading = arrays["fading"]
    if fading.ndim != 4 or fading.shape[1:3] != (m, 9) or fading.shape[0] < 1 or fading.shape[3] < 1:
        raise bad("fading", f"expected shape (slots, {m}, 9, N_t), got {fading.shape}")
    slots, n_t = fading.shape[0], fading.shape[3]
    expected = {"b_raw": (m, 9, 9), "x0": (m, STATE_DIM), "r0": (m, STATE_DIM)}
    for name in SLOT_STREAMS:
        expected[name] = (slots, *slot_shape(name, m, n_t))
    for name, shape in expected.items():
        arr = arrays[name]
        if arr.shape != shape:
            raise bad(name, f"expected shape {shape}, got {arr.shape}")
    for name in ("a_raw", *expected):
        arr = arrays[name]
        if arr.dtype != np.float64:
            raise bad(name, f"expected float64, got {arr.dtype}")
        if not np.all(np.isfinite(arr)):
            idx = np.argwhere(~np.isfinite(arr))[0]
            raise bad(name, f"non-finite value at index {tuple(int(i) for i in idx)}")
    lu = arrays["loss_uniform"]
    if lu.size and (lu.min() < 0.0 or lu.max() >= 1.0):
        raise bad("loss_uniform", "values must lie in [0, 1)")
    model = ModelDraws(a_raw, arrays["b_raw"], arrays["x0"], arrays["r0"])
    return Trace(p, meta, model, {n: arrays[n] for n in SLOT_STREAMS})


def check_compatible(trace: Trace, followers: int, n_t: int, slots: int, source: str) -> None:
    """Raise :class:`ScenarioError` if a scenario cannot be replayed on ``trace``."""
    problems = []
    if trace.followers != followers:
        problems.append((source, "swarm.followers", f"is {followers} but trace {trace.path} holds {trace.followers}"))
    if trace.n_t != n_t:
        problems.append((source, "channel.n_t", f"is {n_t} but trace {trace.path} holds N_t = {trace.n_t}"))
    if trace.slots < slots:
        problems.append((source, "run.slots", f"is {slots} but trace {trace.path} holds only {trace.slots} slots"))
    if problems:
        raise ScenarioError(problems)

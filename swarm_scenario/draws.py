"""Every random draw of a run, from named seeded streams or from a recorded trace.

Each kind of draw has its own stream, a ``numpy.random.Generator(PCG64(SeedSequence(seed,
spawn_key=(k,))))`` with the fixed index ``k`` of :data:`STREAMS`.  Separate streams keep a
process that needs only some draws (the channel emulator draws fading, a follower draws
plant noise) in step with the in-process engine, and keep draws independent of decisions:
every slot draws the same arrays whatever the policy did, so two policies run on one seed
see the same channels and noises (common random numbers).

Per slot the streams yield (M followers, N_t antennas, N_r = 9)::

    fading         (M, 9, N_t)  H_m(t) entries, N(0, 1)
    pilot_noise    (M, 9, N_t)  V_m^p(t) entries, N(0, 1) (scaled by nothing: T = sqrt(P) I)
    channel_noise  (M, 9)       v_m(t) / sqrt(noise_var), N(0, 1)
    plant_noise    (M, 9)       w_m(t) / sqrt(plant_noise_var), N(0, 1)
    loss_uniform   (M, 2)       U[0, 1): state transition and loss draws of the loss model

and once per run ``a_raw`` (M, 9, 9) and ``b_raw`` (M, 9, 9), N(0, 1), in follower order, so the
first followers' matrices do not change when M grows.

Slot draws are generated in chunks of many slots at once.  numpy fills arrays from a
generator in C order, so a chunk of ``k`` slots equals ``k`` single-slot draws (tested).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .batched import run_rows
from .schema import N_R, STATE_DIM

#: Stream name -> spawn-key index.  Never renumber: traces and other implementations rely on it.
STREAMS = {
    "a_raw": 0,
    "b_raw": 1,
    "fading": 2,
    "pilot_noise": 3,
    "channel_noise": 4,
    "plant_noise": 5,
    "loss_uniform": 6,
    "estimator_error": 7,  # per follower (follower_generator), not per slot: quadrotor followers' estimator error
}

SLOT_STREAMS = ("fading", "pilot_noise", "channel_noise", "plant_noise", "loss_uniform")


def stream_generator(seed: int, name: str) -> np.random.Generator:
    """The generator of stream ``name`` under root ``seed``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(STREAMS[name],))))


def follower_generator(seed: int, name: str, follower: int) -> np.random.Generator:
    """Follower ``follower``'s (0-based) own generator of stream ``name`` under root ``seed``: spawn key
    ``(k, follower)``, so what one follower draws does not depend on how many others there are or who hosts them."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(STREAMS[name], follower))))


def slot_shape(name: str, followers: int, n_t: int) -> tuple[int, ...]:
    """Shape of one slot's draw of stream ``name``."""
    return {
        "fading": (followers, N_R, n_t),
        "pilot_noise": (followers, N_R, n_t),
        "channel_noise": (followers, N_R),
        "plant_noise": (followers, STATE_DIM),
        "loss_uniform": (followers, 2),
    }[name]


def _draw(gen: np.random.Generator, name: str, shape: tuple[int, ...]) -> np.ndarray:
    if name == "loss_uniform":
        return gen.random(shape)
    return gen.standard_normal(shape)


@dataclass(frozen=True)
class ModelDraws:
    """Draws made once per run: the raw N(0,1) blocks of A and B.

    A trace also pins the initial state and target (``x0``, ``r0``, each (M, 9)); fresh draws
    leave them ``None`` and the scenario's ``swarm.x0`` / ``swarm.r0`` apply.
    """

    a_raw: np.ndarray  # (M, 9, 9)
    b_raw: np.ndarray  # (M, 9, 9)
    x0: np.ndarray | None = None
    r0: np.ndarray | None = None


@dataclass(frozen=True)
class SlotDraws:
    """One slot's draws (see the module docstring for shapes)."""

    fading: np.ndarray
    pilot_noise: np.ndarray
    channel_noise: np.ndarray
    plant_noise: np.ndarray
    loss_uniform: np.ndarray


class SlotStream:
    """Sequential per-slot draws of one stream, generated in chunks."""

    def __init__(self, seed: int, name: str, shape: tuple[int, ...], chunk_values: int = 1 << 18):
        self.name = name
        self.shape = shape
        self._gen = stream_generator(seed, name)
        per_slot = int(np.prod(shape))
        self._chunk = max(1, chunk_values // max(per_slot, 1))
        self._buf: np.ndarray | None = None
        self._start = 0  # slot index of _buf[0]
        self._next = 0  # next slot expected

    def seek(self, t: int) -> None:
        """Skip to slot ``t`` (a process that joins a run there takes the draws the others took for it)."""
        while self._next < t:
            self.take(self._next)

    def take(self, t: int) -> np.ndarray:
        """The draw of slot ``t``; slots must be taken in order 0, 1, 2, ..."""
        if t != self._next:
            raise ValueError(f"stream {self.name}: slot {t} requested, expected slot {self._next}")
        if self._buf is None or t >= self._start + len(self._buf):
            self._buf = _draw(self._gen, self.name, (self._chunk, *self.shape))
            self._start = t
        self._next = t + 1
        return self._buf[t - self._start]


class SeededDraws:
    """Fresh draws from the named streams of ``seed``."""

    def __init__(self, seed: int, followers: int, n_t: int, streams: tuple[str, ...] = SLOT_STREAMS):
        self.seed = seed
        self.followers = followers
        self.n_t = n_t
        self._streams = {n: SlotStream(seed, n, slot_shape(n, followers, n_t)) for n in streams}

    def model(self) -> ModelDraws:
        a = stream_generator(self.seed, "a_raw").standard_normal((self.followers, STATE_DIM, STATE_DIM))
        b = stream_generator(self.seed, "b_raw").standard_normal((self.followers, STATE_DIM, N_R))
        return ModelDraws(a, b)

    def slot(self, t: int) -> SlotDraws:
        return SlotDraws(**{n: self._streams[n].take(t) for n in SLOT_STREAMS})

    def stream(self, name: str) -> SlotStream:
        return self._streams[name]

    def take(self, name: str, t: int) -> np.ndarray:
        """Slot ``t`` of one stream (slots in order, as :meth:`SlotStream.take`)."""
        return self._streams[name].take(t)

    def seek(self, name: str, t: int) -> None:
        self._streams[name].seek(t)


class StackedDraws:
    """The slot draws of several runs of one shape, stacked run after run: row r M + m of every array is follower
    m of run r, with the values :class:`SeededDraws` of run r's seed gives.  Each distinct seed's streams are drawn
    once (in chunks of many slots; a chunk of k slots equals k single-slot draws), however many runs share it."""

    def __init__(self, seeds: list[int], followers: int, n_t: int, chunk_values: int = 1 << 18):
        self.followers = followers
        distinct = list(dict.fromkeys(seeds))
        self._which = np.array([distinct.index(s) for s in seeds])  # each run's seed, as an index into distinct
        self._gens = {n: [stream_generator(s, n) for s in distinct] for n in SLOT_STREAMS}
        self._shapes = {n: slot_shape(n, followers, n_t) for n in SLOT_STREAMS}
        self._chunk = max(1, chunk_values // (len(distinct) * followers * N_R * n_t))
        self._bufs: dict[str, np.ndarray] = {}
        self._start = 0
        self._next = 0
        self._rows()

    def _rows(self) -> None:
        """Which row of the distinct seeds' draws each row of the stack takes (None: the same rows)."""
        m = self.followers
        rows = run_rows(self._which, m)
        self._map = None if np.array_equal(rows, np.arange(len(rows))) else rows

    def slot(self, t: int) -> SlotDraws:
        """Slot ``t`` of every run (slots in order), each array with R M rows."""
        if t != self._next:
            raise ValueError(f"stacked draws: slot {t} requested, expected slot {self._next}")
        if not self._bufs or t >= self._start + self._chunk:
            self._bufs = {n: self._fill(n) for n in SLOT_STREAMS}
            self._start = t
        self._next = t + 1
        i = t - self._start
        if self._map is None:
            return SlotDraws(**{n: self._bufs[n][i] for n in SLOT_STREAMS})
        return SlotDraws(**{n: self._bufs[n][i][self._map] for n in SLOT_STREAMS})

    def _fill(self, name: str) -> np.ndarray:
        m, shape, gens = self.followers, self._shapes[name], self._gens[name]
        buf = np.empty((self._chunk, len(gens) * m, *shape[1:]))
        for k, gen in enumerate(gens):
            buf[:, k * m:(k + 1) * m] = _draw(gen, name, (self._chunk, *shape))
        return buf

    def keep(self, runs: np.ndarray) -> None:
        """Go on with runs ``runs`` (indices into the current stack, in order) only."""
        m = self.followers
        used, self._which = np.unique(self._which[np.asarray(runs)], return_inverse=True)
        rows = run_rows(used, m)
        self._gens = {n: [g[k] for k in used] for n, g in self._gens.items()}
        self._bufs = {n: b[:, rows] for n, b in self._bufs.items()}
        self._rows()


class RecordingDraws:
    """Wraps a draw source and keeps a copy of everything it hands out, for a trace."""

    def __init__(self, inner, slots: int):
        self.inner = inner
        self.slots = slots
        self._arrays: dict[str, np.ndarray] = {}
        self.recorded = 0
        self._model: ModelDraws | None = None

    def model(self) -> ModelDraws:
        self._model = self.inner.model()
        return self._model

    def slot(self, t: int) -> SlotDraws:
        d = self.inner.slot(t)
        for name in SLOT_STREAMS:
            v = getattr(d, name)
            if name not in self._arrays:
                self._arrays[name] = np.empty((self.slots, *v.shape), dtype=np.float64)
            self._arrays[name][t] = v
        self.recorded = t + 1
        return d

    def arrays(self) -> tuple[ModelDraws, dict[str, np.ndarray]]:
        """The model draws and the slot arrays recorded so far (first ``recorded`` slots)."""
        if self._model is None:
            raise RuntimeError("nothing recorded yet")
        return self._model, {k: v[: self.recorded] for k, v in self._arrays.items()}


class ArrayDraws:
    """Draws replayed from arrays (a loaded trace)."""

    def __init__(self, model: ModelDraws, slot_arrays: dict[str, np.ndarray]):
        self._model = model
        self._arrays = slot_arrays
        self.slots = len(next(iter(slot_arrays.values())))

    def model(self) -> ModelDraws:
        return self._model

    def slot(self, t: int) -> SlotDraws:
        if t >= self.slots:
            raise IndexError(f"trace holds {self.slots} slots, slot {t} requested")
        return SlotDraws(**{n: self._arrays[n][t] for n in SLOT_STREAMS})

    def take(self, name: str, t: int) -> np.ndarray:
        if t >= self.slots:
            raise IndexError(f"trace holds {self.slots} slots, slot {t} requested")
        return self._arrays[name][t]

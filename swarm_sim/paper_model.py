"""The paper's linear swarm model, eq. (2) with the ring coupling of Section IV.

Block row m of ``A`` (9M x 9M) holds ``A_mm`` at block column m and again at block column
``n = (m mod M) + 1`` (1-based), zeros elsewhere; for M = 1 the two coincide and ``A = A_11``.
We store the two nonzero block bands::

    a_self[m]  (9, 9)   block (m, m)
    a_next[m]  (9, 9)   block (m, (m + 1) mod M)   (0-based; zero when M = 1)

so that ``(A x)_m = a_self[m] x_m + a_next[m] x_{m+1}``, O(M) instead of O(M^2).

Dynamics of follower m (eq. 1 read through eq. 2, see docs/paper-notes.md)::

    x_m(t+1) = (A x(t))_m + B_m uhat_m(t) + w_m(t),   w_m ~ N(0, plant_noise_var I_9)
    r(t+1)   = G r(t),  G = target_gain * I

Flying followers (``swarm.model = "quadrotor"``) use the same container for the hover linearisation of
:mod:`swarm_sim.quadrotor_linear` (``a_next = 0``: no physical coupling), with two differences: they hold
their last received setpoint when nothing arrives (``hold_input``: zero-order hold, as PX4 does), and the
formation target moves at a constant velocity, ``G = [[I, dt I, 0], [0, I, 0], [0, 0, I]]`` on each
follower's (position, velocity, rate) blocks (``target_dt`` = the slot length in seconds).

All functions are pure: arrays in, arrays out.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from swarm_scenario.batched import bmv

from swarm_scenario.schema import STATE_DIM, SwarmConfig


@dataclass(frozen=True)
class PaperModel:
    """The linear model of M followers (shapes in the module docstring)."""

    a_self: np.ndarray  # (M, 9, 9)
    a_next: np.ndarray  # (M, 9, 9)
    b: np.ndarray  # (M, 9, 9): B_m, acting on the 9 received values
    target_gain: float
    plant_noise_std: float
    target_dt: float = 0.0  # > 0: the target's positions move by target_dt * its velocity entries per slot
    hold_input: bool = False  # followers hold the last received input (ZOH) instead of zero
    #: The rows hold this many runs of ``followers / runs`` followers each (:func:`stack_models`: row r M + m is
    #: follower m of run r, each run's ring closes on its own rows); 1 for one run.
    runs: int = 1

    @property
    def followers(self) -> int:
        """The number of rows: M for one run (R M for stacked runs)."""
        return self.a_self.shape[0]

    @functools.cached_property
    def _next(self) -> np.ndarray:
        """Index of each follower's ring neighbour (m + 1) mod M (within its run)."""
        k = self.followers
        if self.runs == 1:
            return (np.arange(k) + 1) % k
        m = k // self.runs
        idx = np.arange(k)
        return idx - idx % m + (idx % m + 1) % m

    def a_times(self, x: np.ndarray) -> np.ndarray:
        """``A x`` for ``x`` of shape (M, 9), returned as (M, 9)."""
        out = bmv(self.a_self, x)
        if self.followers > self.runs:
            out += bmv(self.a_next, x[self._next])
        return out

    def step(self, x: np.ndarray, received: np.ndarray, plant_noise_unit: np.ndarray) -> np.ndarray:
        """One slot of eq. (2): ``A x + B_m uhat_m + w_m``, all (M, 9)."""
        return self.a_times(x) + bmv(self.b, received) + self.plant_noise_std * plant_noise_unit

    def target_step(self, r: np.ndarray) -> np.ndarray:
        """``r(t+1) = G r(t)``."""
        out = self.target_gain * r
        if self.target_dt:
            out[..., :3] += self.target_dt * r[..., 3:6]
        return out

    def g_matrix(self) -> np.ndarray:
        """``G`` of one follower (9, 9)."""
        g = self.target_gain * np.eye(STATE_DIM)
        g[:3, 3:6] += self.target_dt * np.eye(3)
        return g

    def dense_a(self) -> np.ndarray:
        """The full ``A`` (9M x 9M)."""
        return dense_ring(self.a_self, self.a_next)

    def dense_b_hat(self, m: int) -> np.ndarray:
        """``Bhat_m``: B_m zero-padded to (9M x 9) at block row m (0-based)."""
        out = np.zeros((STATE_DIM * self.followers, self.b.shape[2]))
        out[STATE_DIM * m: STATE_DIM * (m + 1)] = self.b[m]
        return out


def stack_models(models: list[PaperModel]) -> PaperModel:
    """One model whose rows are the runs' followers, run after run (``runs = len(models)``).

    The runs must share M and every scalar (target, noise, hold); each keeps its own matrices, and
    :meth:`PaperModel.a_times` and :meth:`PaperModel.step` on the stack give each run's rows the bits they
    give alone (the same per-row operations)."""
    first = models[0]
    for mdl in models[1:]:
        if (mdl.followers, mdl.target_gain, mdl.plant_noise_std, mdl.target_dt, mdl.hold_input, mdl.runs) != \
                (first.followers, first.target_gain, first.plant_noise_std, first.target_dt, first.hold_input,
                 first.runs):
            raise ValueError("stack_models: the runs differ in M or in a scalar of the model")
    return dataclasses.replace(
        first,
        a_self=np.concatenate([mdl.a_self for mdl in models]),
        a_next=np.concatenate([mdl.a_next for mdl in models]),
        b=np.concatenate([mdl.b for mdl in models]),
        runs=first.runs * len(models),
    )


def dense_ring(a_self: np.ndarray, a_next: np.ndarray) -> np.ndarray:
    """Assemble the 9M x 9M ring-coupled matrix from its two block bands."""
    m_count, n, _ = a_self.shape
    out = np.zeros((n * m_count, n * m_count))
    for m in range(m_count):
        rows = slice(n * m, n * (m + 1))
        out[rows, rows] += a_self[m]
        if m_count > 1:
            nxt = (m + 1) % m_count
            out[rows, n * nxt: n * (nxt + 1)] += a_next[m]
    return out


def spectral_radius(a_self: np.ndarray, a_next: np.ndarray) -> float:
    """Largest |eigenvalue| of the ring-coupled A (dense for 9M <= 1200, sparse Arnoldi beyond)."""
    m_count, n, _ = a_self.shape
    if n * m_count <= 1200:
        return float(np.max(np.abs(np.linalg.eigvals(dense_ring(a_self, a_next)))))
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    blocks = [[None] * m_count for _ in range(m_count)]
    for m in range(m_count):
        blocks[m][m] = sp.csr_matrix(a_self[m])
        nxt = (m + 1) % m_count
        blocks[m][nxt] = sp.csr_matrix(a_next[m]) if blocks[m][nxt] is None else blocks[m][nxt] + a_next[m]
    mat = sp.bmat(blocks, format="csr")
    # a fixed start vector: ARPACK's default is random, which made A (rescaled by this radius) differ in its last
    # bits from one call to the next, so that two processes of one run (or two runs of one seed) disagreed
    vals = spla.eigs(mat, k=6, which="LM", return_eigenvectors=False, tol=1e-12, maxiter=100_000,
                     v0=np.ones(mat.shape[0]))
    return float(np.max(np.abs(vals)))


def _per_follower(value: float | tuple[float, ...], followers: int) -> np.ndarray:
    row = np.full(STATE_DIM, float(value)) if np.isscalar(value) else np.asarray(value, dtype=float)
    return np.tile(row, (followers, 1))


def initial_state(cfg: SwarmConfig, spacing_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``x(0)`` and ``r(0)`` as (M, 9) arrays from the scenario.

    Flying followers: follower m's target starts at ``formation_origin_m`` plus its home's offset
    (``spacing_m * (m - 1)`` east) and moves at ``formation_velocity_mps``; the follower starts hovering
    over its home at the target's height (the state after the leader's takeoff).
    """
    if cfg.model == "paper":
        return _per_follower(cfg.x0, cfg.followers), _per_follower(cfg.r0, cfg.followers)
    m = cfg.followers
    homes = np.zeros((m, 3))
    homes[:, 1] = spacing_m * np.arange(m)
    r0 = np.zeros((m, STATE_DIM))
    r0[:, :3] = homes + np.asarray(cfg.formation_origin_m, dtype=float)
    r0[:, 3:6] = np.asarray(cfg.formation_velocity_mps, dtype=float)
    x0 = np.zeros((m, STATE_DIM))
    x0[:, :2] = homes[:, :2]
    x0[:, 2] = r0[:, 2]
    return x0, r0


def quadrotor_model(cfg: SwarmConfig, slot_s: float) -> PaperModel:
    """The hover linearisation of the quadrotor under PX4-style control, one slot of ``slot_s`` seconds.

    Every follower gets the same reduced (a, b) of :func:`swarm_sim.quadrotor_linear.linearize_hover`
    (``swarm.airframe``), no coupling, zero-order hold of the setpoint and a constant-velocity target.
    """
    from .quadrotor_linear import linearize_hover
    from .quadrotor_params import airframe

    lin = _hover_linearization(airframe(cfg.airframe), round(slot_s, 9), linearize_hover)
    m = cfg.followers
    return PaperModel(a_self=np.tile(lin.a, (m, 1, 1)), a_next=np.zeros((m, STATE_DIM, STATE_DIM)),
                      b=np.tile(lin.b, (m, 1, 1)), target_gain=1.0,
                      plant_noise_std=float(np.sqrt(cfg.plant_noise_var)), target_dt=slot_s, hold_input=True)


_LINEARIZATIONS: dict = {}


def _hover_linearization(params, slot_s: float, linearize):
    key = (params, slot_s)
    if key not in _LINEARIZATIONS:
        _LINEARIZATIONS[key] = linearize(params, slot_s)
    return _LINEARIZATIONS[key]


def build_paper_model(cfg: SwarmConfig, a_raw: np.ndarray, b_raw: np.ndarray) -> PaperModel:
    """The model of Section IV from raw N(0,1) draws ``a_raw`` (M, 9, 9) and ``b_raw`` (M, 9, 9).

    ``A_{m,n} = A_{m,m}`` for ``n = (m mod M) + 1``: the coupling block equals the diagonal one.
    ``swarm.a_scale`` multiplies the blocks; ``swarm.a_spectral_radius`` rescales A to that
    spectral radius (computed on the assembled A).
    """
    m = cfg.followers
    if a_raw.shape != (m, STATE_DIM, STATE_DIM) or b_raw.shape[:2] != (m, STATE_DIM):
        raise ValueError(f"raw draws have shapes {a_raw.shape}, {b_raw.shape}; expected ({m}, 9, 9)")
    a_self = np.array(a_raw, dtype=float)
    a_next = a_self.copy() if m > 1 else np.zeros_like(a_self)
    if cfg.a_scale is not None:
        a_self *= cfg.a_scale
        a_next *= cfg.a_scale
    elif cfg.a_spectral_radius is not None:
        rho = spectral_radius(a_self, a_next)
        if rho == 0.0:
            raise ValueError("A is nilpotent (spectral radius 0); cannot rescale it")
        a_self *= cfg.a_spectral_radius / rho
        a_next *= cfg.a_spectral_radius / rho
    return PaperModel(
        a_self=a_self,
        a_next=a_next,
        b=cfg.b_scale * np.asarray(b_raw, dtype=float),
        target_gain=cfg.target_gain,
        plant_noise_std=float(np.sqrt(cfg.plant_noise_var)),
    )


@dataclass(frozen=True)
class PaperSetup:
    """What every process of a run derives from its scenario: the model, x(0), r(0) and the draws."""

    model: PaperModel
    x0: np.ndarray  # (M, 9)
    r0: np.ndarray  # (M, 9)
    draws: object  # SeededDraws or ArrayDraws: .model(), .slot(t)
    trace_path: str | None


def paper_setup(scenario, source: str = "scenario", streams=None) -> PaperSetup:
    """Model and draw source of a scenario: seeded, or replayed from ``replay.trace``.

    The in-process engine, the followers, the emulator and the leader all call this, so they see the
    same A, B, x(0), r(0) and per-slot draws.  ``streams`` limits a seeded source to the slot streams a
    process needs (all by default).
    """
    from swarm_scenario.draw_source import scenario_draws

    sw = scenario.swarm
    draws = scenario_draws(scenario, streams)
    md = draws.model()
    if scenario.replay.trace is not None:
        x0, r0 = np.array(md.x0), np.array(md.r0)
    else:
        x0, r0 = initial_state(sw, scenario.sim.spacing_m)
    slot_s = scenario.run.slot_ms / 1000.0
    if sw.matrices is not None:
        model = load_matrices(sw, source)
        if sw.model != "paper":
            model = dataclasses.replace(model, target_dt=slot_s, hold_input=True)
    elif sw.model != "paper":
        model = quadrotor_model(sw, slot_s)
    else:
        model = build_paper_model(sw, md.a_raw, md.b_raw)
    return PaperSetup(model, x0, r0, draws, scenario.replay.trace)


def load_matrices(sw: SwarmConfig, source: str = "scenario") -> PaperModel:
    """The model from ``swarm.matrices`` (an .npz with a_self, a_next, b, each (M, 9, 9)), validated."""
    from swarm_scenario.validate import ScenarioError

    def bad(reason: str):
        return ScenarioError([(source, "swarm.matrices", f"{sw.matrices}: {reason}")])

    from swarm_scenario.files import NotReadable, open_npz

    try:
        with open_npz(sw.matrices, ".npz of model matrices") as z:  # (a text file: "not a zip archive")
            arrays = {k: z[k] for k in ("a_self", "a_next", "b") if k in z.files}
    except NotReadable as exc:
        raise bad(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported, never a traceback
        raise bad(f"not a readable .npz ({type(exc).__name__}: {exc})") from None
    for k in ("a_self", "a_next", "b"):
        if k not in arrays:
            raise bad(f"array {k!r} missing")
        a = arrays[k]
        if a.shape != (sw.followers, STATE_DIM, STATE_DIM) or a.dtype.kind != "f":
            raise bad(f"{k} has shape {a.shape} ({a.dtype}), expected ({sw.followers}, 9, 9) floats")
        if not np.all(np.isfinite(a)):
            raise bad(f"{k} has non-finite entries")
    return PaperModel(a_self=arrays["a_self"].astype(float), a_next=arrays["a_next"].astype(float),
                      b=arrays["b"].astype(float), target_gain=sw.target_gain,
                      plant_noise_std=float(np.sqrt(sw.plant_noise_var)))

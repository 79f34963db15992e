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

All functions are pure: arrays in, arrays out.
"""
from __future__ import annotations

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

    @property
    def followers(self) -> int:
        return self.a_self.shape[0]

    @property
    def _next(self) -> np.ndarray:
        """Index of each follower's ring neighbour (m + 1) mod M."""
        return (np.arange(self.followers) + 1) % self.followers

    def a_times(self, x: np.ndarray) -> np.ndarray:
        """``A x`` for ``x`` of shape (M, 9), returned as (M, 9)."""
        out = bmv(self.a_self, x)
        if self.followers > 1:
            out += bmv(self.a_next, x[self._next])
        return out

    def step(self, x: np.ndarray, received: np.ndarray, plant_noise_unit: np.ndarray) -> np.ndarray:
        """One slot of eq. (2): ``A x + B_m uhat_m + w_m``, all (M, 9)."""
        return self.a_times(x) + bmv(self.b, received) + self.plant_noise_std * plant_noise_unit

    def target_step(self, r: np.ndarray) -> np.ndarray:
        """``r(t+1) = G r(t)``."""
        return self.target_gain * r

    def dense_a(self) -> np.ndarray:
        """The full ``A`` (9M x 9M)."""
        return dense_ring(self.a_self, self.a_next)

    def dense_b_hat(self, m: int) -> np.ndarray:
        """``Bhat_m``: B_m zero-padded to (9M x 9) at block row m (0-based)."""
        out = np.zeros((STATE_DIM * self.followers, self.b.shape[2]))
        out[STATE_DIM * m: STATE_DIM * (m + 1)] = self.b[m]
        return out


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
    vals = spla.eigs(mat, k=6, which="LM", return_eigenvectors=False, tol=1e-12, maxiter=100_000)
    return float(np.max(np.abs(vals)))


def _per_follower(value: float | tuple[float, ...], followers: int) -> np.ndarray:
    row = np.full(STATE_DIM, float(value)) if np.isscalar(value) else np.asarray(value, dtype=float)
    return np.tile(row, (followers, 1))


def initial_state(cfg: SwarmConfig) -> tuple[np.ndarray, np.ndarray]:
    """``x(0)`` and ``r(0)`` as (M, 9) arrays from the scenario."""
    return _per_follower(cfg.x0, cfg.followers), _per_follower(cfg.r0, cfg.followers)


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
    from swarm_scenario.draws import SLOT_STREAMS, SeededDraws
    from swarm_scenario.trace import check_compatible, read_trace

    sw, ch = scenario.swarm, scenario.channel
    if scenario.replay.trace is not None:
        trace = read_trace(scenario.replay.trace)
        check_compatible(trace, sw.followers, ch.n_t, scenario.run.slots, source)
        draws = trace.draws()
        md = draws.model()
        x0, r0 = np.array(md.x0), np.array(md.r0)
    else:
        draws = SeededDraws(scenario.run.seed, sw.followers, ch.n_t, streams=SLOT_STREAMS if streams is None
                            else tuple(streams))
        md = draws.model()
        x0, r0 = initial_state(sw)
    if sw.matrices is not None:
        model = load_matrices(sw, source)
    else:
        model = build_paper_model(sw, md.a_raw, md.b_raw)
    return PaperSetup(model, x0, r0, draws, scenario.replay.trace)


def load_matrices(sw: SwarmConfig, source: str = "scenario") -> PaperModel:
    """The model from ``swarm.matrices`` (an .npz with a_self, a_next, b, each (M, 9, 9)), validated."""
    from swarm_scenario.validate import ScenarioError

    def bad(reason: str):
        return ScenarioError([(source, "swarm.matrices", f"{sw.matrices}: {reason}")])

    try:
        with np.load(sw.matrices, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("a_self", "a_next", "b") if k in z.files}
    except FileNotFoundError:
        raise bad("file not found") from None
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

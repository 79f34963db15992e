"""A Gymnasium environment for learning the transmit decision (docs/api.md, "Learning the trigger").

One step is one slot of the in-process engine (:class:`groundstation.lab.stepper.SlotStepper`: the engine's own
calls, a slot at a time).  The agent decides, per follower, whether to transmit; what is sent is the ``semantic``
policy's input for that follower (the CSI-aware ridge solution at the price per watt ``leader.gamma``: what
``semantic`` would send if it sent), optionally scaled per follower.

- **action**: ``MultiBinary(M)``, delta per follower; with ``gain_scale=True`` a ``Dict`` of ``transmit``
  (``MultiBinary(M)``) and ``scale`` (``Box(0, 2, (M,))``, multiplying the input);
- **observation** (``Dict``, float64): what the leader knows at the start of the slot: ``x``, ``r`` (M, 9) (the
  state as read over the float32 wire), ``hhat`` (M, 9, N_t) the CSI estimate, ``predicted_error`` (M, 9)
  ``A x - G r`` (the next error in silence), ``gain`` (M,) the expected drop in next slot's error cost if the
  follower is served (``semantic``'s gain: it serves iff gain > P_on plus the noise a reception brings), ``power``
  (M,) what serving would radiate, W, and ``budget`` (3,): the fraction of the run done, the average power spent so
  far, W, and the scenario's average budget ``leader.power.average_dbw`` in W (0 without one);
- **reward**: ``-(error cost after the slot) - price_per_transmission * (transmissions) - price_per_watt *
  (radiated W)``; prices default to ``leader.p_on`` and ``leader.gamma``;
- **episode**: ``run.slots`` slots (truncated), or until the run diverges (terminated, as the engine stops);
- **seeding**: ``reset(seed=s)`` runs the scenario with ``run.seed = s`` (the draws of ``swarm run --seed s``);
  ``reset()`` without a seed draws the next run seed from the environment's generator: the same seed gives the
  same episode.

The environment does not enforce a power budget (the price per watt is how the agent is charged); ``info`` has
the slot's ``cost`` (and ``cost_per_follower``, ``||x_m - r_m||^2`` after the slot), ``transmissions`` (and
``delta``), ``power_w`` (and ``power_per_follower``) and ``lost``, and, at the end, the run's ``summary``.

Registered as ``SwarmTransmit-v0``: ``gymnasium.make("swarm.env:SwarmTransmit-v0", scenario=...)``;
:func:`make_vector` steps several seeds (``gymnasium.vector.SyncVectorEnv``).
"""
from __future__ import annotations

import dataclasses

import gymnasium
import numpy as np
from gymnasium import spaces

from groundstation.lab.blas import limited
from groundstation.lab.stepper import SlotStepper
from groundstation.policies import Decision
from groundstation.policies.semantic import SemanticPolicy, ridge_gain
from swarm_scenario.batched import bmv, rowdot
from swarm_scenario.schema import PowerConfig, dbw_to_w

from .api import scenario as build_scenario

#: The default scenario: the quickstart's swarm (four followers of the open-loop-unstable family, pilot CSI), 200
#: slots, no budget.
DEFAULT = {
    "run": {"name": "gym", "seed": 1, "slots": 200},
    "swarm": {"followers": 4, "a_spectral_radius": 1.05, "x0": 0.01, "r0": 1.0},
    "channel": {"n_t": 12, "noise_var": 0.01, "noise_only_when_received": True, "csi": "pilot",
                "pilot_power_dbw": 20.0},
    "leader": {"policy": "semantic", "p_on": 4.0},
}

ENV_ID = "SwarmTransmit-v0"


def actuator(ctx) -> SemanticPolicy:
    """The input of a served follower: ``semantic`` serving everyone, without a budget (price ``gamma``)."""
    leader = dataclasses.replace(ctx.leader, power=PowerConfig(),
                                 semantic=dataclasses.replace(ctx.leader.semantic, trigger="always"))
    return SemanticPolicy(dataclasses.replace(ctx, leader=leader))


class SwarmTransmitEnv(gymnasium.Env):
    """One slot per step; the action is who is served (module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, scenario=None, overrides: tuple[str, ...] = (), price_per_transmission: float | None = None,
                 price_per_watt: float | None = None, gain_scale: bool = False):
        self.base = build_scenario(DEFAULT if scenario is None else scenario, *overrides)
        if self.base.swarm.model != "paper":
            raise ValueError("the environment runs the paper's linear followers (swarm.model = 'paper')")
        lead = self.base.leader
        self.price_tx = float(lead.p_on if price_per_transmission is None else price_per_transmission)
        self.price_w = float(lead.gamma if price_per_watt is None else price_per_watt)
        if not (np.isfinite(self.price_tx) and np.isfinite(self.price_w)) or self.price_tx < 0 or self.price_w < 0:
            raise ValueError("prices per transmission and per watt are finite and >= 0")
        self.budget_w = 0.0 if lead.power.average_dbw is None else dbw_to_w(lead.power.average_dbw)
        m, n_t = self.base.swarm.followers, self.base.channel.n_t
        self.gain_scale = gain_scale
        binary = spaces.MultiBinary(m)
        self.action_space = spaces.Dict({"transmit": binary, "scale": spaces.Box(0.0, 2.0, (m,), np.float64)}) \
            if gain_scale else binary
        free = lambda *shape: spaces.Box(-np.inf, np.inf, shape, np.float64)  # noqa: E731
        self.observation_space = spaces.Dict({
            "x": free(m, 9), "r": free(m, 9), "hhat": free(m, 9, n_t), "predicted_error": free(m, 9),
            "gain": free(m), "power": spaces.Box(0.0, np.inf, (m,), np.float64),
            "budget": spaces.Box(0.0, np.inf, (3,), np.float64)})
        self.stepper: SlotStepper | None = None

    # -- gymnasium ---------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        with limited():  # (one BLAS thread, as the engine's runs: groundstation/lab/blas.py)
            return self._reset(seed)

    def _reset(self, seed):
        super().reset(seed=seed)
        run_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2 ** 31 - 1))
        sc = dataclasses.replace(self.base, run=dataclasses.replace(self.base.run, seed=run_seed))
        self.stepper = SlotStepper(sc)
        self.act = actuator(self.stepper.setup.ctx)
        self.spent = 0.0
        return self._observe(), {"seed": run_seed}

    def step(self, action):
        with limited():
            return self._step(action)

    def _step(self, action):
        if self.stepper is None or self.stepper.done:
            raise RuntimeError("step() before reset() or after the episode ended")
        if self.gain_scale:
            delta = np.asarray(action["transmit"]).astype(bool)
            u = self._u * np.asarray(action["scale"], dtype=float)[:, None]
        else:
            delta, u = np.asarray(action).astype(bool), self._u
        if delta.shape != self._u.shape[:1]:
            raise ValueError(f"action has {delta.shape} transmit decisions, expected ({self._u.shape[0]},)")
        out = self.stepper.step(Decision(delta, np.where(delta[:, None], u, 0.0)))
        power = float(out.delivery.power.sum())
        self.spent += power
        n = int(delta.sum())
        reward = -out.cost - self.price_tx * n - self.price_w * power
        err = self.stepper.x - self.stepper.r
        info = {"cost": out.cost, "transmissions": n, "power_w": power, "lost": int(out.delivery.lost.sum()),
                "cost_per_follower": np.einsum("mi,mi->m", err, err), "delta": delta,
                "power_per_follower": out.delivery.power}
        terminated = not out.alive
        truncated = out.alive and self.stepper.done
        if self.stepper.done:
            info["summary"] = self.stepper.summary(status="diverged" if terminated else "completed")
            obs = self._last_obs
        else:
            obs = self._observe()
        return obs, float(reward), terminated, truncated, info

    # -- what the leader knows ---------------------------------------------------------------------------
    def _observe(self) -> dict:
        st = self.stepper
        obs = st.observe()
        act = self.act
        f, c = act.problem(obs)
        self._u = act.decide(obs).u
        p = rowdot(self._u, self._u)
        lam = act.ridge_price()
        gain = act.p_d * ridge_gain(bmv(f, self._u), p, lam, lam)  # (semantic's gain; u is the ridge solution at lam)
        done = st.t / st.scenario.run.slots
        avg = self.spent / st.t if st.t else 0.0
        self._last_obs = {"x": obs.x.copy(), "r": obs.r.copy(), "hhat": obs.hhat.copy(), "predicted_error": c,
                          "gain": gain, "power": p, "budget": np.array([done, avg, self.budget_w])}
        return self._last_obs

    def semantic_action(self, obs: dict) -> np.ndarray:
        """What ``semantic`` (without a budget) would decide on ``obs``: serve iff the gain beats P_on (plus the
        noise a reception brings) -- the reference a learned trigger is measured against."""
        return (obs["gain"] > self.act.tx_cost).astype(np.int8)


def make_vector(num_envs: int, **kwargs) -> gymnasium.vector.SyncVectorEnv:
    """``num_envs`` environments stepped together (seeds given to ``reset(seed=[...])``, or one seed for the
    first and the next ones after it, as Gymnasium's vector environments do)."""
    return gymnasium.vector.SyncVectorEnv([lambda: SwarmTransmitEnv(**kwargs) for _ in range(num_envs)])


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="swarm.env:SwarmTransmitEnv")

"""Learn a transmit trigger with a plain policy gradient (REINFORCE, numpy only) in the Gymnasium environment, then
compare it at equal transmission rate with ``semantic`` and the paper's baselines (docs/results.md, "A learned
trigger").

The trigger is logistic per follower: serve follower m with probability ``sigmoid(theta . phi_m)``, with features
``phi_m = [1, log(gain_m / price), log ||c_m||^2, log power_m]`` from what the leader knows (the environment's
observation: ``semantic``'s expected gain of serving, the predicted error ``c = A x - G r``, the power serving
would radiate).  What is sent is ``semantic``'s input, so the trigger alone is learned.  Training maximises the
per-follower return ``-sum_t g^t (||e_m(t+1)||^2 + price * delta_m(t))`` (the coupling between followers is left
to the dynamics), with a per-slot baseline over the batch and Adam steps; deployed, the trigger serves iff its
probability is above 1/2.

Then, on evaluation seeds the training never saw, as ``swarm.run`` runs (the learned trigger as a policy object):
the learned trigger's rate and error; ``semantic`` with P_on bisected to the same rate; the baselines
(``periodic_pid`` over its period, ``triggered_pid`` and ``triggered_lqr`` over sigma) interpolated to that rate
along their fronts (log error linear in the rate), or named out of range or diverged.

    .venv/bin/python examples/learn_trigger.py                 # about 2-3 minutes on 2 cores
    .venv/bin/python examples/learn_trigger.py --iterations 2 --episodes 2 --slots 30 --eval-slots 50 --eval-seeds 2
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import time

import numpy as np

import swarm
from swarm import Decision
from swarm.env import DEFAULT, SwarmTransmitEnv, actuator

#: The price per transmission of training, and semantic's P_on for the same objective.
PRICE = 10.0
#: The scenario: the environment's default (the quickstart's swarm, no budget), open-loop unstable (spectral
#: radius 1.05) or, with --family stable, the stable feasible family's 0.95.
FAMILIES = {"unstable": (), "stable": ("swarm.a_spectral_radius=0.95",)}
FAMILY: tuple[str, ...] = ()


def features(gain: np.ndarray, c: np.ndarray, power: np.ndarray, price: float | None = None) -> np.ndarray:
    """(M, 4): bias, log(gain / price), log ||c||^2, log power (floored: a follower with nothing to gain)."""
    tiny = 1e-12
    price = PRICE if price is None else price
    return np.stack([np.ones_like(gain), np.log(np.maximum(gain, tiny) / price),
                     np.log(np.maximum(np.einsum("mi,mi->m", c, c), tiny)), np.log(np.maximum(power, tiny))], axis=1)


def _obs_features(obs: dict) -> np.ndarray:
    return features(obs["gain"], obs["predicted_error"], obs["power"])


class LearnedTrigger:
    """The deployed trigger as a policy of one's own (``swarm.run(..., policy=functools.partial(LearnedTrigger,
    theta=theta))``): serve iff ``theta . phi_m > 0`` (greedy), or, with ``sample`` (a seed), with probability
    ``sigmoid(theta . phi_m)`` as in training, from a generator of its own; the input is ``semantic``'s, exactly as
    in the environment."""

    name = "learned_trigger"

    def __init__(self, ctx, theta, sample: int | None = None):
        self.theta = np.asarray(theta, dtype=float)
        self.act = actuator(ctx)
        self.rng = None if sample is None else np.random.default_rng(sample)

    def decide(self, obs):
        act = self.act
        f, c = act.problem(obs)
        u = act.decide(obs).u
        p = np.einsum("mk,mk->m", u, u)
        fu = np.einsum("mik,mk->mi", f, u)
        lam = act.err_var * act.err_weight + act.price() / act.p_d
        gain = act.p_d * (np.einsum("mi,mi->m", fu, fu) + lam * p)
        logit = features(gain, c, p) @ self.theta
        if self.rng is None:
            fire = logit > 0
        else:
            fire = self.rng.random(len(logit)) < 1.0 / (1.0 + np.exp(-np.clip(logit, -30, 30)))
        return Decision(fire, np.where(fire[:, None], u, 0.0))


def train(iterations: int = 40, episodes: int = 8, slots: int = 200, discount: float = 0.8, lr: float = 0.1,
          seed: int = 0, log=print) -> np.ndarray:
    """REINFORCE on the environment (module docstring); returns theta on the raw features of :func:`features`.

    The features are standardised with their mean and spread over one episode of coin-flip triggering (so that
    the bias and the slopes learn at one pace); the returned theta has that folded in."""
    env = SwarmTransmitEnv(overrides=(*FAMILY, f"run.slots={slots}"), price_per_transmission=PRICE)
    rng = np.random.default_rng(seed)
    mu, sd = _feature_scale(env, rng)
    theta = np.zeros(4)
    m1, m2 = np.zeros(4), np.zeros(4)
    for it in range(iterations):
        grad, stats = np.zeros(4), []
        batch = [_rollout(env, 10_000 + it * episodes + ep, theta, mu, sd, rng, discount) for ep in range(episodes)]
        horizon = min(len(b[2]) for b in batch)
        base = np.mean([b[2][:horizon] for b in batch], axis=(0, 2))  # per-slot baseline
        scale = np.std(np.concatenate([b[2][:horizon].ravel() for b in batch])) + 1e-9
        for phi, score, go, rate, cost in batch:
            adv = (go[:horizon] - base[:, None]) / scale
            grad += np.einsum("tmk,tm,tm->k", phi[:horizon], score[:horizon], adv) / (horizon * go.shape[1])
            stats.append((rate, cost))
        grad /= episodes
        m1 = 0.9 * m1 + 0.1 * grad
        m2 = 0.999 * m2 + 0.001 * grad ** 2
        theta = theta + lr * (m1 / (1 - 0.9 ** (it + 1))) / (np.sqrt(m2 / (1 - 0.999 ** (it + 1))) + 1e-8)
        rate, cost = np.mean([s[0] for s in stats]), np.mean([s[1] for s in stats])
        log(f"iteration {it + 1:3d}: rate {rate:.3f}  cost + price per follower-slot {cost:.3f}")
    raw = theta / sd
    raw[0] = theta[0] - np.sum(theta[1:] * mu[1:] / sd[1:])
    return raw


def _feature_scale(env, rng) -> tuple[np.ndarray, np.ndarray]:
    """Mean and spread of the features over one training episode of coin flips (the bias kept as it is)."""
    obs, _ = env.reset(seed=9_999)
    phis, done = [], False
    while not done:
        phis.append(_obs_features(obs))
        obs, _, term, trunc, _ = env.step((rng.random(len(obs["gain"])) < 0.5).astype(np.int8))
        done = term or trunc
    phis = np.concatenate(phis)
    mu, sd = phis.mean(axis=0), phis.std(axis=0)
    mu[0], sd[0] = 0.0, 1.0
    return mu, np.where(sd > 0, sd, 1.0)


def _rollout(env, seed, theta, mu, sd, rng, discount):
    """One episode sampled from the trigger: standardised features, score (a - p), per-follower discounted
    returns, rate, mean cost + price per follower-slot."""
    obs, _ = env.reset(seed=seed)  # training seeds: never the evaluation's
    phis, acts, scores, rews, done = [], [], [], [], False
    while not done:
        phi = (_obs_features(obs) - mu) / sd
        p = 1.0 / (1.0 + np.exp(-np.clip(phi @ theta, -30, 30)))
        a = (rng.random(p.shape) < p).astype(np.int8)
        obs, _, term, trunc, info = env.step(a)
        phis.append(phi)
        acts.append(a)
        scores.append(a - p)
        rews.append(-info["cost_per_follower"] - PRICE * a)
        done = term or trunc
    rews = np.array(rews)
    go, acc = np.zeros_like(rews), np.zeros(rews.shape[1])
    for t in range(len(rews) - 1, -1, -1):
        acc = rews[t] + discount * acc
        go[t] = acc
    return np.array(phis), np.array(scores), go, float(np.mean(acts)), float(-rews.mean())


def _runs(seeds, slots, **kw) -> list[tuple[float, float | None]]:
    """(transmission rate, average error cost or None if diverged) of each seed's run."""
    out = []
    for s in seeds:
        res = swarm.run(DEFAULT, *FAMILY, f"run.slots={slots}", seed=s, trajectory=False, **kw)
        out.append((res.summary["transmission_rate_mean"], res.summary["average_error_cost"]))
    return out


def _evaluate(seeds, slots, **kw) -> tuple[float, float | None]:
    """Mean transmission rate and mean average error over ``seeds`` (None if a run diverged)."""
    return _mean(_runs(seeds, slots, **kw))


def _mean(runs) -> tuple[float, float | None]:
    errs = [e for _, e in runs]
    return float(np.mean([r for r, _ in runs])), None if any(e is None for e in errs) else float(np.mean(errs))


def _at_rate(front: list[tuple[float, float | None]], rate: float) -> tuple[float | None, str]:
    """Log error interpolated at ``rate`` along a front of (rate, error) points (error None: diverged)."""
    pts = sorted((r, e) for r, e in front if e is not None)
    if not pts:
        return None, f"diverged at every value (rates {min(r for r, _ in front):.3f} to {max(r for r, _ in front):.3f})"
    if not pts[0][0] - 0.01 <= rate <= pts[-1][0] + 0.01:
        return None, (f"its stable points (rates {pts[0][0]:.3f} to {pts[-1][0]:.3f}) do not reach {rate:.3f};"
                      f" diverged at rates {sorted(round(r, 3) for r, e in front if e is None)}")
    for (r0, e0), (r1, e1) in zip(pts, pts[1:]):
        if r0 <= rate <= r1 and r1 > r0:
            w = (rate - r0) / (r1 - r0)
            return math.exp((1 - w) * math.log(e0) + w * math.log(e1)), f"interpolated between rates {r0:.3f}, {r1:.3f}"
    r, e = min(pts, key=lambda p: abs(p[0] - rate))
    return e, f"nearest point, rate {r:.3f}"


def compare(theta: np.ndarray, seeds=range(1, 7), slots: int = 500, sample: int | None = None) -> dict:
    """The learned trigger (greedy, or sampled with the seed ``sample``) against semantic and the baselines at its
    transmission rate (module docstring)."""
    seeds = list(seeds)
    learned = _runs(seeds, slots, policy=functools.partial(LearnedTrigger, theta=theta, sample=sample))
    rate, err = _mean(learned)
    out = {"family": list(FAMILY), "price": PRICE, "seeds": seeds, "slots": slots, "theta": [float(v) for v in theta],
           "deploy": "greedy" if sample is None else f"sampled (seed {sample})",
           "followers": swarm.scenario(DEFAULT, *FAMILY).swarm.followers,
           "learned": {"rate": rate, "error": err, "per_seed": learned}}
    lo, hi = 0.0, 100.0  # semantic's rate falls with P_on: bisect to the learned trigger's rate
    front, per_seed = [], []
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        runs = _runs(seeds, slots, policy="semantic", leader={"p_on": mid})
        front.append(_mean(runs))
        per_seed.append(runs)
        lo, hi = (mid, hi) if front[-1][0] > rate else (lo, mid)
    e, how = _at_rate(front, rate)
    # paired by seed: semantic's error at each seed's own learned rate, along that seed's front
    paired = [(_at_rate([runs[k] for runs in per_seed], learned[k][0])[0], learned[k][1]) for k in range(len(seeds))]
    diffs = [math.log(le / se) for se, le in paired if se is not None and le is not None]
    pairs = {"semantic_error": [p[0] for p in paired], "learned_error": [p[1] for p in paired],
             "mean_log_ratio_learned_over_semantic": float(np.mean(diffs)) if diffs else None,
             "seeds_learned_lower": sum(d < -1e-12 for d in diffs), "seeds_compared": len(diffs)}  # (not roundoff)
    out["semantic"] = {"p_on": [lo, hi], "error": e, "how": how + f" (P_on in [{lo:.3f}, {hi:.3f}])",
                       "front": [{"rate": r, "error": er} for r, er in front], "paired_by_seed": pairs}
    out["semantic_same_price"] = dict(zip(("rate", "error"), _evaluate(seeds, slots, policy="semantic",
                                                                         leader={"p_on": PRICE})))
    sweeps = {"periodic_pid": ("period", [1, 2, 3, 4, 6, 8, 12]),
              "triggered_pid": ("sigma", [0.25, 0.5, 1, 2, 3, 4]),
              "triggered_lqr": ("sigma", [0.25, 0.5, 1, 2, 3, 4])}
    for name, (key, values) in sweeps.items():
        front = [_evaluate(seeds, slots, policy=name, leader={"baselines": {key: v}}) for v in values]
        e, how = _at_rate(front, rate)
        out[name] = {"error": e, "how": how, "front": [{key: v, "rate": r, "error": er}
                                                       for v, (r, er) in zip(values, front)]}
    always = _evaluate(seeds, slots, policy="semantic", leader={"semantic": {"trigger": "always"}})
    out["always_transmit"] = {"rate": always[0], "error": always[1]}
    out["idle"] = dict(zip(("rate", "error"), _evaluate(seeds, slots, policy="idle")))
    return out


def table(res: dict) -> str:
    """The comparison as a Markdown table."""
    rate = res["learned"]["rate"]
    family = " ".join(res["family"]) or "the environment default"
    lines = [f"At the learned trigger's transmission rate {rate:.3f} ({res['deploy']}; {len(res['seeds'])} evaluation"
             f" seeds x {res['slots']} slots, no budget, {family}):", "",
             "| scheme | rate | average error cost | how |", "|---|---|---|---|"]
    fmt = lambda e: "diverged" if e is None else f"{e:.3f}"  # noqa: E731
    lines.append(f"| learned trigger | {rate:.3f} | {fmt(res['learned']['error'])} | theta = "
                 f"{np.round(res['theta'], 3).tolist()} |")
    for name in ("semantic", "periodic_pid", "triggered_pid", "triggered_lqr"):
        b = res[name]
        lines.append(f"| {name} | {rate:.3f} | {'-' if b['error'] is None else fmt(b['error'])} | {b['how']} |")
    a, p = res["always_transmit"], res["semantic_same_price"]
    lines.append(f"| semantic, P_on = {PRICE:g} (the training price) | {p['rate']:.3f} | {fmt(p['error'])} | |")
    lines.append(f"| always transmit (semantic's input) | {a['rate']:.3f} | {fmt(a['error'])} | |")
    m = res["followers"]
    objective = lambda r: None if r["error"] is None else r["error"] / m + res["price"] * r["rate"]  # noqa: E731
    named = (("learned", res["learned"]), ("semantic at the training price", p), ("never transmitting", res["idle"]))
    parts = [f"{label} {'diverged' if r['error'] is None else format(objective(r), '.4g')}" for label, r in named]
    lines += ["", "The training objective, error / M + price x rate per follower-slot: "
              + ", ".join(parts) + "."]
    pb = res["semantic"]["paired_by_seed"]
    if pb["seeds_compared"]:
        ratio = math.exp(pb["mean_log_ratio_learned_over_semantic"])
        lines += ["", f"Paired by seed (semantic interpolated at each seed's own learned rate): learned / semantic"
                      f" error = {ratio:.4f} (geometric mean), learned lower in {pb['seeds_learned_lower']} of"
                      f" {pb['seeds_compared']} seeds."]
    return "\n".join(lines)


def main(argv=None) -> int:
    global FAMILY, PRICE
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--slots", type=int, default=200, help="slots per training episode")
    ap.add_argument("--eval-seeds", type=int, default=6)
    ap.add_argument("--eval-slots", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0, help="seed of the trigger's own draws in training")
    ap.add_argument("--family", choices=sorted(FAMILIES), default="unstable")
    ap.add_argument("--price", type=float, default=PRICE, help="price per transmission (semantic's P_on for the"
                                                                  " same objective)")
    ap.add_argument("--deploy", choices=("greedy", "sample"), default="greedy",
                    help="greedy: serve iff the probability is above 1/2; sample: draw as in training (seed 0)")
    ap.add_argument("--out", help="write the comparison as JSON here")
    args = ap.parse_args(argv)
    FAMILY, PRICE = FAMILIES[args.family], args.price
    t0 = time.perf_counter()
    theta = train(args.iterations, args.episodes, args.slots, seed=args.seed)
    t1 = time.perf_counter()
    res = compare(theta, range(1, 1 + args.eval_seeds), args.eval_slots, None if args.deploy == "greedy" else 0)
    res["train_s"], res["compare_s"] = t1 - t0, time.perf_counter() - t1
    print(table(res))
    print(f"\ntraining {res['train_s']:.0f} s, comparison {res['compare_s']:.0f} s")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(res, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

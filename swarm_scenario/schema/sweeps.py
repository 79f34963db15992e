"""Sweep and trade-off files: a scenario plus ``[sweep]`` or ``[tradeoff]``."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..validate import spec
from .units import POLICIES, NAME
from .scenario import Scenario


#: Sweep axes are dotted scenario keys; these are the numeric ones a sweep may vary.
SWEEPABLE = (
    "swarm.followers", "swarm.a_scale", "swarm.a_spectral_radius", "swarm.b_scale", "swarm.plant_noise_var",
    "swarm.target_gain", "channel.n_t", "channel.noise_var", "channel.pilot_power_dbw",
    "leader.p_on", "leader.gamma", "leader.power.average_dbw", "leader.power.peak_dbw", "leader.power.queue_v",
    "leader.baselines.period", "leader.baselines.sigma", "run.slots", "leader.riccati.design_price",
    "leader.csi_lqr.input_weight",
)
#: Sweepable keys that take integers.
INTEGER_KEYS = frozenset({"swarm.followers", "channel.n_t", "leader.baselines.period", "run.slots"})


@dataclass(frozen=True)
class SweepConfig:
    """``[sweep]``: vary one scenario key over values, for several policies and seeds."""

    name: str = field(default="sweep", metadata=spec(
        "Name of the sweep (output folder and figure file names): letters, digits, '_' and '-', at most 64."))
    parameter: str = field(default="swarm.followers", metadata=spec("Dotted scenario key on the x axis.",
                                                                     choices=SWEEPABLE))
    values: tuple[float, ...] = field(default=(2.0, 4.0), metadata=spec("Values of the parameter."))
    policies: tuple[str, ...] = field(default=("semantic",), metadata=spec("Policies compared.", choices=POLICIES))
    seeds: int = field(default=3, metadata=spec("Number of seeds per point: run.seed, run.seed + 1, ...", ge=1,
                                                le=10_000))
    title: str = field(default="", metadata=spec("Figure title."))
    xlabel: str = field(default="", metadata=spec("x axis label (default: the parameter)."))
    logx: bool = field(default=False, metadata=spec("Logarithmic x axis."))

    def _check(self):
        if not NAME.fullmatch(self.name):
            yield "name", f"{self.name!r} is not a name (letters, digits, '_' and '-', at most 64): folders and" \
                          " figures are named after it"
        if len(set(self.values)) != len(self.values):
            yield "values", "contains duplicates"
        if len(set(self.policies)) != len(self.policies):
            yield "policies", "contains duplicates"
        if self.parameter in INTEGER_KEYS:
            for i, v in enumerate(self.values):
                if v != int(v):
                    yield f"values[{i}]", f"{self.parameter} takes integers, got {v:g}"


@dataclass(frozen=True)
class SweepFile(Scenario):
    """A sweep file: a base scenario plus a ``[sweep]`` section."""

    sweep: SweepConfig = field(default_factory=SweepConfig, metadata=spec("[sweep]"))


@dataclass(frozen=True)
class SeriesConfig:
    """``[[tradeoff.series]]``: one front of a trade-off file: a policy over its own parameter, with fixed overrides."""

    label: str = field(metadata=spec("Name of the series (legend, CSV, claims); unique in the file."))
    policy: str = field(metadata=spec("Policy of every point of the series.", choices=POLICIES))
    parameter: str | None = field(default=None, metadata=spec(
        "Dotted scenario key varied along the front (unset: a single point).", choices=SWEEPABLE))
    values: tuple[float, ...] | None = field(default=None, metadata=spec("Values of the parameter."))
    overrides: tuple[str, ...] | None = field(default=None, metadata=spec(
        "Fixed KEY=VALUE overrides of every point of the series, as with --set (e.g."
        " 'leader.semantic.trigger=\"always\"')."))
    reference: str | None = field(default=None, metadata=spec(
        "Label of the always-transmit series this front is checked against (the trade-off target)."))

    def _check(self):
        if (self.parameter is None) != (self.values is None):
            yield "values" if self.values is None else "parameter", "set both parameter and values, or neither"
        if self.values is not None:
            if len(set(self.values)) != len(self.values):
                yield "values", "contains duplicates"
            if self.parameter in INTEGER_KEYS:
                for i, v in enumerate(self.values):
                    if v != int(v):
                        yield f"values[{i}]", f"{self.parameter} takes integers, got {v:g}"
        for i, item in enumerate(self.overrides or ()):
            key = item.split("=", 1)[0].strip()
            if "=" not in item:
                yield f"overrides[{i}]", f"expected KEY=VALUE, got {item!r}"
            elif key == "leader.policy":
                yield f"overrides[{i}]", "the policy is the series' own key 'policy'"
            elif key == self.parameter:
                yield f"overrides[{i}]", f"{key} is the series' parameter"


@dataclass(frozen=True)
class TradeoffConfig:
    """``[tradeoff]``: transmission rate against average error, one front per series, seed-paired."""

    series: tuple[SeriesConfig, ...] = field(metadata=spec("The fronts ([[tradeoff.series]])."))
    name: str = field(default="tradeoff", metadata=spec(
        "Name of the trade-off sweep (output folder and figure file names): letters, digits, '_' and '-', at most"
        " 64."))
    seeds: int = field(default=5, metadata=spec("Number of seeds per point: run.seed, run.seed + 1, ...", ge=1,
                                                le=10_000))
    title: str = field(default="", metadata=spec("Figure title."))
    target_error_ratio: float = field(default=1.1, metadata=spec(
        "Target: a front within this factor of its reference's (always-transmit) error ...", gt=1.0, le=1e6))
    target_rate: float = field(default=0.3, metadata=spec(
        "... using at most this transmission rate (fraction of follower-slots).", gt=0.0, le=1.0))
    compare: str | None = field(default=None, metadata=spec(
        "Label of the series compared with every other point at equal transmission rate (seed-paired; a"
        " single-point series: with every other point as run)."))

    def _check(self):
        if not NAME.fullmatch(self.name):
            yield "name", f"{self.name!r} is not a name (letters, digits, '_' and '-', at most 64): folders and" \
                          " figures are named after it"
        labels = [s.label for s in self.series]
        seen = set()
        for i, label in enumerate(labels):
            if label in seen:
                yield f"series[{i}].label", f"duplicate label {label!r}"
            seen.add(label)
        for i, s in enumerate(self.series):
            if s.reference is not None and s.reference not in seen:
                yield f"series[{i}].reference", f"no series labelled {s.reference!r}"
            if s.reference == s.label:
                yield f"series[{i}].reference", "a series cannot be its own reference"
        if self.compare is not None and self.compare not in seen:
            yield "compare", f"no series labelled {self.compare!r}"


@dataclass(frozen=True)
class TradeoffFile(Scenario):
    """A trade-off file: a base scenario plus a ``[tradeoff]`` section."""

    tradeoff: TradeoffConfig = field(default=None, metadata=spec("[tradeoff]"))  # type: ignore[assignment]

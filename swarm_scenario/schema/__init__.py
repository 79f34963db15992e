"""The one scenario schema, read by the ground station, the simulator and the channel emulator.

A scenario file (TOML) fully defines a run.  Each section is a frozen dataclass; every field
documents its meaning and unit, and states the values it admits.  Files are turned into these
objects by :func:`swarm_scenario.load.load_scenario`, which rejects unknown keys, wrong types
and impossible values with ``file: key: reason`` before anything runs.

Notation follows the paper (``docs/paper-notes.md``): M followers, N_t leader antennas,
N_r = 9 receive antennas per follower (one per setpoint field), state dimension 9.

One module per section: :mod:`.units`, :mod:`.run`, :mod:`.swarm`, :mod:`.channel`, :mod:`.leader`, :mod:`.sim`,
:mod:`.fabric`, :mod:`.scenario`, :mod:`.sweeps`; every name is importable from here.
"""
from .units import (
    N_R, STATE_DIM, POLICIES, USER_POLICY, LEADER_POLICIES, NAME, BIG, BIG_GAIN, SMALL, MAX_FOLLOWER_SLOTS, MAX_CSI_ENTRIES, TIME_BOOT_MS_END,
    dbw_to_w, w_to_dbw,
)
from .run import RunConfig
from .swarm import SwarmConfig
from .channel import NoLoss, BernoulliLoss, GilbertElliottLoss, SnrOutageLoss, LossConfig, ChannelConfig
from .leader import (
    PowerConfig, PaperPolicyConfig, SemanticPolicyConfig, RiccatiPolicyConfig, CsiLqrConfig, BaselineConfig,
    ConnectionConfig, FlightConfig, EnvelopeConfig, UserPolicyConfig, LeaderConfig,
)
from .sim import DEFAULT_RATES_HZ, StreamRates, Px4Params, SimConfig
from .fabric import LinkConfig, ZenohConfig, PX4_UNSIGNED, SigningConfig, ReplayConfig
from .scenario import Scenario
from .sweeps import SWEEPABLE, INTEGER_KEYS, SweepConfig, SweepFile, SeriesConfig, TradeoffConfig, TradeoffFile

__all__ = [
    'N_R', 'STATE_DIM', 'POLICIES', 'USER_POLICY', 'LEADER_POLICIES', 'NAME', 'BIG', 'BIG_GAIN', 'SMALL', 'MAX_FOLLOWER_SLOTS', 'MAX_CSI_ENTRIES',
    'TIME_BOOT_MS_END', 'dbw_to_w', 'w_to_dbw', 'RunConfig', 'SwarmConfig', 'NoLoss', 'BernoulliLoss',
    'GilbertElliottLoss', 'SnrOutageLoss', 'LossConfig', 'ChannelConfig', 'PowerConfig', 'PaperPolicyConfig',
    'SemanticPolicyConfig', 'RiccatiPolicyConfig', 'CsiLqrConfig', 'BaselineConfig', 'ConnectionConfig',
    'FlightConfig', 'EnvelopeConfig', 'UserPolicyConfig', 'LeaderConfig', 'DEFAULT_RATES_HZ', 'StreamRates', 'Px4Params',
    'SimConfig', 'LinkConfig', 'ZenohConfig', 'PX4_UNSIGNED', 'SigningConfig', 'ReplayConfig', 'Scenario',
    'SWEEPABLE', 'INTEGER_KEYS', 'SweepConfig', 'SweepFile', 'SeriesConfig', 'TradeoffConfig', 'TradeoffFile',
]

"""The processes of a distributed run started one by one: ``swarm sim``, ``swarm link``, ``swarm leader``,
``swarm router`` and ``swarm secrets``."""
from __future__ import annotations

from swarm_scenario.validate import ScenarioError

from .common import _overrides


def cmd_sim(args) -> int:
    from swarm_scenario.load import load_scenario
    from swarm_sim import runner

    overrides = _overrides(args)
    scenario = load_scenario(args.scenario, overrides)
    return runner.main(args, scenario, overrides)


def cmd_link(args) -> int:
    from link import emulator
    from swarm_scenario.load import load_scenario

    return emulator.main(args, load_scenario(args.scenario, _overrides(args)))


def cmd_leader(args) -> int:
    from swarm_scenario.load import load_scenario

    from .. import leader

    return leader.main(args, load_scenario(args.scenario, _overrides(args)))


def cmd_router(args) -> int:
    """A Zenoh router-mode session (for hosts without zenohd): routes between clients and peers."""
    import signal
    import time
    from dataclasses import replace

    from link import fabric
    from swarm_scenario.schema import ZenohConfig

    base = ZenohConfig()
    if args.scenario is not None:  # its [zenoh] security keys: TLS, user/password, protocols, restrict_keys
        from swarm_scenario.load import load_scenario

        base = load_scenario(args.scenario, args.set or []).zenoh
    cfg = replace(base, mode="router", listen=tuple(args.listen), connect=tuple(args.connect or ()))
    session = fabric.open_session(cfg)
    extra = f"; only {cfg.prefix}/** is routed" if cfg.restrict_keys else ""
    print(f"router: {session.info.zid()} listening on {', '.join(args.listen)}{extra}", flush=True)
    stop = fabric.SignalFlag()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop.handler())
    while not stop.is_set():  # (no Event: a handler must not take the lock the main thread may hold in wait())
        time.sleep(0.2)
    session.close()
    return 0


def cmd_secrets(args) -> int:
    """``swarm secrets DIR``: a fresh signing key and Zenoh credentials for one run of processes started by hand."""
    from swarm_scenario.load import load_scenario
    from swarm_scenario.schema import Scenario

    from .. import secrets

    sc = load_scenario(args.scenario) if args.scenario is not None else Scenario()  # (before anything is written)
    try:
        made = secrets.make(args.folder)
    except OSError as exc:
        raise ScenarioError([(args.folder, "", str(exc))]) from None
    signing, zenoh = secrets.overrides(sc, made)
    print(f"secrets: {made.folder} (signing.key, zenoh.pw, credentials.txt; mode 0600 in a 0700 folder)")
    print("give every process of the run these options (the paths cross command lines, the secrets do not):")
    print(" ".join(f"--set '{o}'" for o in signing + zenoh))
    print(f"remove the folder when the run is over: rm -r {made.folder}")
    return 0

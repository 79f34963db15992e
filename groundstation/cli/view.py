"""``swarm view``: the live web page of a run (its scenario file: over the run's Zenoh prefix) or of a finished
results folder (with a time slider).  docs/view.md."""
from __future__ import annotations

import sys
from pathlib import Path

from swarm_scenario.validate import ScenarioError

from .common import _overrides


def cmd_view(args) -> int:
    from ..view.server import serve

    target = Path(args.target)
    if args.port is not None and not 0 <= args.port <= 65535:
        raise ScenarioError([("--port", "", f"{args.port} is not a port number (0..65535; 0: a free one)")])
    port = 5006 if args.port is None else args.port
    if target.is_dir():
        if args.set:
            raise ScenarioError([("--set", "", "a results folder is shown as it was run: --set is for a scenario "
                                               "file (a live run)")])
        from ..view.folder import load_folder
        from ..view.page import folder_document

        load_folder(target)  # a folder that cannot be read is refused before the server starts
        return serve(lambda doc: folder_document(doc, lambda: load_folder(target)), args.host, port)
    if not target.exists():
        raise ScenarioError([(str(target), "", "no such file or folder (swarm view takes a scenario file, for a "
                                               "live run, or a results folder)")])
    return _live(args, target, port)


def _live(args, target: Path, port: int) -> int:
    import numpy as np

    from link import fabric
    from swarm_scenario.load import load_scenario
    from swarm_sim.paper_model import paper_setup

    from ..policies.base import Budget
    from ..view.frames import ViewData
    from ..view.live import LIVE_CAPACITY, LiveSource
    from ..view.page import live_document
    from ..view.server import serve

    overrides = _overrides(args)
    sc = load_scenario(str(target), overrides)
    ps = paper_setup(sc, str(target), streams=())
    data = ViewData(sc.run.slots, sc.swarm.followers, ps.r0, ps.model.target_step,
                    Budget.from_config(sc.leader.power).as_dict(), capacity=LIVE_CAPACITY)
    data.status.name, data.status.policy = sc.run.name, sc.leader.policy
    # the scenario's own listen endpoints are its processes' (a fixed port would collide): the view listens on a
    # free port of its own unless told otherwise (--set zenoh.listen=...), and connects where the scenario says
    told = any(o.split("=", 1)[0].strip() == "zenoh.listen" for o in overrides)
    listen = None if told else ([] if sc.zenoh.mode == "client" else ["tcp/127.0.0.1:0"])
    session = fabric.open_session(sc.zenoh, listen=listen)
    source = LiveSource(session, sc.zenoh.prefix, data, ps.r0, ps.model.g_matrix(),
                        slot_s=sc.run.slot_ms / 1e3 if sc.run.clock == "realtime" else None)
    data.set_position(0, np.asarray(ps.x0)[:, :2], float(np.sum((ps.x0 - ps.r0) ** 2)))
    print(f"swarm view: following {sc.zenoh.prefix}/** ({sc.swarm.followers} followers, {sc.run.slots} slots)",
          file=sys.stderr, flush=True)

    def stop():
        source.close()
        session.close()

    return serve(lambda doc: live_document(doc, source, data), args.host, port, on_stop=stop)

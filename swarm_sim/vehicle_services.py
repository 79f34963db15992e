"""The follower's answers to the MAVLink services PX4 runs besides commands: parameters, missions, FTP, PING,
TIMESYNC (what each answers, and where it was measured: docs/protocol.md, "Parameters, missions, FTP").

Functions ``(core, link, msg, now)`` over a :class:`~swarm_sim.vehicle.VehicleCore`, dispatched by message name
(:data:`SERVICES`); replies go out on the link the request came in on.
"""
from __future__ import annotations

from mavwire.codec import Msg

from . import ftp as ftp_server
from . import statustext as st


def param_request_list(core, link, m, now):
    if core.for_me(m):
        for msg in core.params.all_msgs():
            core.send(link, msg)


def param_request_read(core, link, m, now):
    if core.for_me(m):
        name = core.params.lookup(m.param_id, m.param_index)
        if name is not None:
            core.send(link, core.params.value_msg(name))
        else:
            core.stats["param read of an unknown parameter"] += 1


def param_set(core, link, m, now):
    """Known name, its own type: PARAM_VALUE now, and a copy on every link at the next telemetry step (PX4's
    change broadcast); unknown name or another type: nothing (as PX4); out of our range: the current value."""
    if not core.for_me(m):
        return
    name, refused = core.params.set(m.param_id, m.param_value, m.param_type)
    if name is None:
        core.stats["param set of an unknown parameter or type"] += 1
        return
    core.send(link, core.params.value_msg(name))
    if refused:
        core.stats["param set refused"] += 1
        core.say(now, st.WARNING, f"swarm sim: {refused}")
        return
    core.broadcast(core.params.value_msg(name))
    core.sync_params()


def _mission(handler, core, link, m, now, *extra):
    if core.for_me(m):
        core.mission_link = link
        for msg in handler(m, (m.get_srcSystem(), m.get_srcComponent()), now, *extra):
            core.send(link, msg)


def mission_count(core, link, m, now):
    _mission(core.missions.on_count, core, link, m, now)


def mission_item(core, link, m, now):
    _mission(core.missions.on_item, core, link, m, now)


def mission_request_list(core, link, m, now):
    _mission(core.missions.on_request_list, core, link, m, now)


def mission_request_int(core, link, m, now):
    _mission(core.missions.on_request, core, link, m, now, True)


def mission_request(core, link, m, now):
    _mission(core.missions.on_request, core, link, m, now, False)


def mission_ack(core, link, m, now):
    _mission(core.missions.on_ack, core, link, m, now)


def mission_clear_all(core, link, m, now):
    _mission(core.missions.on_clear_all, core, link, m, now)


def mission_set_current(core, link, m, now):
    _mission(core.missions.on_set_current, core, link, m, now)


def ftp(core, link, m, now):
    if core.for_me(m):
        reply = ftp_server.answer(m, (m.get_srcSystem(), m.get_srcComponent()))
        if reply is not None:
            core.send(link, reply)


def ping(core, link, m, now):
    if m.target_system == 0 and m.target_component == 0:  # a request (a reply to ours is addressed to us)
        core.send(link, Msg("PING", {"time_usec": m.time_usec, "seq": m.seq,
                                     "target_system": m.get_srcSystem(), "target_component": m.get_srcComponent()}))


def timesync(core, link, m, now):
    if m.tc1 == 0:  # a request: our time in ns (never 0, which would be a request again)
        core.send(link, Msg("TIMESYNC", {"tc1": max(int(now * 1e9), 1), "ts1": m.ts1}))


SERVICES = {
    "PARAM_REQUEST_LIST": param_request_list,
    "PARAM_REQUEST_READ": param_request_read,
    "PARAM_SET": param_set,
    "MISSION_COUNT": mission_count,
    "MISSION_ITEM_INT": mission_item,
    "MISSION_ITEM": mission_item,
    "MISSION_REQUEST_LIST": mission_request_list,
    "MISSION_REQUEST_INT": mission_request_int,
    "MISSION_REQUEST": mission_request,
    "MISSION_ACK": mission_ack,
    "MISSION_CLEAR_ALL": mission_clear_all,
    "MISSION_SET_CURRENT": mission_set_current,
    "FILE_TRANSFER_PROTOCOL": ftp,
    "PING": ping,
    "TIMESYNC": timesync,
}

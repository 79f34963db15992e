"""The MAVLink codec (mavwire/codec.py): streams split anywhere, out-of-range floats, the dialect's names."""
from __future__ import annotations

import math

import pytest

from mavwire.codec import Codec, Msg, has_message, mav, message_class, message_id, message_name

F32_MAX = 3.4028234663852886e38


def setpoint(**over) -> Msg:
    fields = {"time_boot_ms": 0, "target_system": 1, "target_component": 1, "coordinate_frame": mav.MAV_FRAME_LOCAL_NED,
              "type_mask": 0x0C00, "x": 0.0, "y": 0.0, "z": 0.0, "vx": 0.0, "vy": 0.0, "vz": 0.0, "afx": 0.0,
              "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": 0.0}
    return Msg("SET_POSITION_TARGET_LOCAL_NED", {**fields, **over})


@pytest.mark.parametrize("cut", [1, 5, 13, 37, 51])
def test_a_byte_stream_cut_anywhere_gives_every_message_once_in_order(cut):
    tx, rx = Codec(7, 1), Codec(1, 1)
    data = tx.encode_many([setpoint(x=float(i)) for i in range(4)])
    got = []
    for i in range(0, len(data), cut):
        got += rx.decode_stream(data[i:i + cut])
    assert [m.x for m in got] == [0.0, 1.0, 2.0, 3.0] and [m.get_seq() for m in got] == [0, 1, 2, 3]
    assert rx.stats.messages_in == 4 and rx.stats.malformed == 0
    # garbage between frames is counted and skipped; the next frame still comes through
    more = rx.decode_stream(b"\x00\x01garbage" + tx.encode(setpoint(x=9.0)))
    assert [m.x for m in more] == [9.0] and rx.stats.messages_in == 5 and rx.stats.malformed >= 1


def test_finite_values_beyond_float32_go_out_as_infinities_and_the_rest_unchanged():
    """pymavlink's struct packing raises on them; a diverging simulation must still say so on the wire.  Values
    exactly at +-float32 max, NaN and ordinary ones pass as they are (also inside array fields)."""
    rx = Codec(1, 1)
    tx = Codec(7, 1)
    (m,) = rx.decode(tx.encode(setpoint(x=1e39, y=-1e39, z=F32_MAX, vx=-F32_MAX, vy=float("nan"), vz=0.25)))
    assert (m.x, m.y, m.z, m.vx, m.vz) == (math.inf, -math.inf, F32_MAX, -F32_MAX, 0.25) and math.isnan(m.vy)
    odo = {"time_usec": 0, "frame_id": mav.MAV_FRAME_LOCAL_NED, "child_frame_id": mav.MAV_FRAME_BODY_FRD,
           "x": 1e40, "y": 0.0, "z": 0.0, "q": [1.0, 0.0, 0.0, 0.0], "vx": 0.0, "vy": 0.0, "vz": 0.0,
           "rollspeed": 0.0, "pitchspeed": 0.0, "yawspeed": 0.0, "pose_covariance": [1e39] + [0.5] * 20,
           "velocity_covariance": [-1e39] + [0.0] * 20, "reset_counter": 0, "estimator_type": 0, "quality": 0}
    (o,) = rx.decode(tx.encode(Msg("ODOMETRY", odo)))
    assert o.x == math.inf and o.pose_covariance[0] == math.inf and o.pose_covariance[1] == 0.5
    assert o.velocity_covariance[0] == -math.inf
    assert tx.seq == 2 and rx.stats.malformed == 0


def test_the_dialects_names_and_ids():
    assert has_message("HEARTBEAT") and not has_message("NO_SUCH_MESSAGE")
    assert message_id("HEARTBEAT") == 0 and message_name(0) == "HEARTBEAT" and message_name(2 ** 23) is None
    assert message_class("COMMAND_LONG") is message_class("COMMAND_LONG")
    with pytest.raises(KeyError, match="no MAVLink message named 'NOPE' in the common dialect"):
        message_class("NOPE")


def test_datagrams_are_parsed_alone_and_every_problem_is_counted():
    tx, rx = Codec(7, 1), Codec(1, 1)
    frame = tx.encode(setpoint(x=1.5))
    assert rx.decode(b"") == [] and rx.stats.malformed == 1 and rx.stats.datagrams_in == 1
    assert rx.decode(frame[:-3]) == [] and rx.stats.malformed == 2  # truncated: dropped with its datagram
    (m,) = rx.decode(frame)  # not glued to the truncated bytes of the previous datagram
    assert m.x == 1.5 and rx.stats.messages_in == 1 and rx.stats.datagrams_in == 3
    bad = bytearray(frame)
    bad[-1] ^= 0xFF  # CRC
    assert rx.decode(bytes(bad)) == [] and rx.stats.malformed == 3
    assert tx.stats.messages_out == 1 and tx.stats.bytes_out == len(frame)

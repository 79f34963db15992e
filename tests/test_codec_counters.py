"""The codec's counters and its per-datagram parser reset (mavwire/codec.py), counted by hand.

Oracles: the module docstring (a datagram is parsed on its own, bytes of a truncated frame are dropped with it;
an empty datagram, a truncated frame and any exception from the decoder each count one malformed; nothing
raises) and ``CodecStats`` (counters that add up over the codec's life).  Found untested by the mutation pass
of issue 17.
"""
from __future__ import annotations

from mavwire.codec import Codec, Msg, mav


def heartbeat() -> Msg:
    return Msg("HEARTBEAT", {"type": mav.MAV_TYPE_GCS, "autopilot": mav.MAV_AUTOPILOT_INVALID, "base_mode": 0,
                             "custom_mode": 0, "system_status": mav.MAV_STATE_ACTIVE, "mavlink_version": 3})


def test_the_codec_names_its_endpoint():
    tx, rx = Codec(7, 3), Codec(1, 1)
    assert (tx.sysid, tx.compid) == (7, 3)
    (m,) = rx.decode(tx.encode(heartbeat()))
    assert (m.get_srcSystem(), m.get_srcComponent()) == (tx.sysid, tx.compid)


def test_outgoing_counters_add_up():
    tx = Codec(7, 1)
    frames = [tx.encode(heartbeat()) for _ in range(3)]
    assert tx.stats.messages_out == 3
    assert tx.stats.bytes_out == sum(len(f) for f in frames) > len(frames[0])


def test_incoming_counters_add_up_over_datagrams():
    tx, rx = Codec(7, 1), Codec(1, 1)
    for _ in range(3):
        assert len(rx.decode(tx.encode(heartbeat()))) == 1
    assert rx.stats.messages_in == 3 and rx.stats.datagrams_in == 3 and rx.stats.malformed == 0
    assert rx.decode(b"") == [] and rx.decode(b"") == []
    assert rx.stats.malformed == 2 and rx.stats.datagrams_in == 5


def test_one_byte_left_of_a_frame_is_a_truncated_frame():
    """A frame followed by the first byte of another (the MAVLink 2 marker): one message, one malformed."""
    tx, rx = Codec(7, 1), Codec(1, 1)
    got = rx.decode(tx.encode(heartbeat()) + b"\xfd")
    assert len(got) == 1 and rx.stats.malformed == 1


def test_each_short_datagram_counts_once():
    """Datagrams of one or two bytes that start like a frame: each is one truncated frame, whatever came before
    (the parser starts afresh on every datagram)."""
    tx, rx = Codec(7, 1), Codec(1, 1)
    for n, data in enumerate([b"\xfd", b"\xfd\x09", b"\xfe", b"\xfd"], start=1):
        assert rx.decode(data) == []
        assert rx.stats.malformed == n
    assert len(rx.decode(tx.encode(heartbeat()))) == 1 and rx.stats.malformed == 4


def test_an_exception_from_the_decoder_is_counted_once_and_not_raised():
    tx, rx = Codec(7, 1), Codec(1, 1)
    assert rx.decode(b"") == []  # one malformed before

    def broken(_data):
        raise RuntimeError("a decoder bug")

    rx._mav.parse_buffer = broken
    assert rx.decode(tx.encode(heartbeat())) == []
    assert rx.stats.malformed == 2 and rx.stats.messages_in == 0
    del rx._mav.parse_buffer  # the real parser again: the next datagram is read as usual
    assert len(rx.decode(tx.encode(heartbeat()))) == 1 and rx.stats.malformed == 2

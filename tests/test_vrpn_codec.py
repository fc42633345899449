"""VRPN codec: captured bytes decode as the reference says, and bad input never escapes the receiver."""

from __future__ import annotations

import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lander_hil.protocols.vrpn import wire
from lander_hil.protocols.vrpn.connection import (BadMessage, ConnectionBroken, PeerCookie, PingReceived,
                                                  PongReceived, SenderDescribed, State, TrackerPose,
                                                  TrackerVelocity, TypeDescribed, UdpDescribed, VrpnEndpoint)

NOW = 1797178260.5

# Capture frame 18 of the reference (§9): a 176-byte datagram with cf1 (sender 1) and pad (sender 2).
CAPTURED_DATAGRAM = bytes.fromhex(
    "00000058 6b1ec394 00089e8f 00000001 00000004 00000000"
    "00000000 00000000 3fdb9c46487625c4 3fd02d0ec64747e6 3ff0000000000000"
    "0000000000000000 0000000000000000 0000000000000000 3ff0000000000000"
    "00000058 6b1ec394 00089e8f 00000002 00000004 00000001"
    "00000000 00000000" + "0000000000000000" * 6 + "3ff0000000000000")

# The annotated TYPE_DESCRIPTION of §5 (type 4 = Pos_Quat), with non-zero padding as in captures.
CAPTURED_TYPE_DESCRIPTION = bytes.fromhex(
    "00000032 6b1ec394 0008484d 00000004 fffffffe 00000008 00000016"
    "7672706e5f547261636b657220506f735f5175617400" "00255652504e")


def describe(sender: int, type_id: int, name: str, seq: int = 0) -> bytes:
    return wire.encode_message(NOW, sender, type_id, seq, wire.encode_name(name))


def open_client(peer_senders: dict[int, str] | None = None, peer_types: dict[int, str] | None = None) -> VrpnEndpoint:
    """A client endpoint that has accepted a server cookie and learnt the server's names."""
    ep = VrpnEndpoint(tcp_only=False, udp_receive=("127.0.0.1", 50000))
    ep.start(NOW)
    data = wire.COOKIE
    for sid, name in (peer_senders or {0: wire.CONTROL_SENDER, 1: "cf1", 2: "pad"}).items():
        data += describe(sid, wire.SENDER_DESCRIPTION, name)
    for tid, name in (peer_types or dict(enumerate(wire.STANDARD_TYPES))).items():
        data += describe(tid, wire.TYPE_DESCRIPTION, name)
    ep.receive_tcp(data, NOW)
    ep.data_to_send()
    return ep


def test_cookie_is_the_captured_24_bytes() -> None:
    assert wire.COOKIE == bytes.fromhex("7672706e3a207665722e2030372e3338 2020300000000000")
    assert wire.check_cookie(wire.COOKIE) == 0


@pytest.mark.parametrize("cookie, problem", [
    (b"vrpn: ver. 08.00  0\0\0\0\0\0", "not VRPN 07"),
    (b"HTTP/1.1 200 OK\r\n\r\n\0\0\0\0\0", "not VRPN 07"),
    (b"vrpn: ver. 07.38  9\0\0\0\0\0", "log mode"),
])
def test_bad_cookie_breaks_the_connection_with_a_reason(cookie: bytes, problem: str) -> None:
    ep = VrpnEndpoint(tcp_only=True)
    events = ep.receive_tcp(cookie, NOW)
    assert ep.state is State.CLOSED
    assert isinstance(events[-1], ConnectionBroken) and problem in events[-1].reason


def test_other_minor_version_is_accepted() -> None:
    ep = VrpnEndpoint(tcp_only=True)
    events = ep.receive_tcp(b"vrpn: ver. 07.35  0\0\0\0\0\0", NOW)
    assert events == [PeerCookie("07.35", 0)] and ep.state is State.OPEN


def test_captured_type_description_and_datagram_decode_to_the_reference_values() -> None:
    ep = open_client(peer_types={})
    events = ep.receive_tcp(CAPTURED_TYPE_DESCRIPTION + b"\xaa\xbb", NOW)  # + 2 bytes of the next message
    assert events == [TypeDescribed(4, "vrpn_Tracker Pos_Quat")]
    ep.receive_tcp(b"", NOW)
    ep2 = open_client()
    poses = ep2.receive_udp(CAPTURED_DATAGRAM, NOW)
    assert [p.sender for p in poses] == ["cf1", "pad"]
    cf1 = poses[0]
    assert isinstance(cf1, TrackerPose) and cf1.channel == "udp" and cf1.sensor == 0
    assert cf1.position == (0.43141324116058066, 0.25275010455254543, 1.0)
    assert cf1.orientation == (0.0, 0.0, 0.0, 1.0)
    assert cf1.source_time == pytest.approx(1797178260.564879)


def test_ids_are_mapped_by_name_not_assumed() -> None:
    """A server that numbers things differently (cf1 = 7, Pos_Quat = 42) still decodes."""
    ep = open_client(peer_senders={7: "cf1"}, peer_types={42: wire.TYPE_POS_QUAT, 4: "something else"})
    msg = wire.encode_message(NOW, 7, 42, 0, wire.POS_QUAT.pack(0, 0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0))
    wrong_type = wire.encode_message(NOW, 7, 4, 1, wire.POS_QUAT.pack(0, 0, 9.0, 9.0, 9.0, 0.0, 0.0, 0.0, 1.0))
    events = ep.receive_udp(msg + wrong_type, NOW)
    assert len(events) == 1 and isinstance(events[0], TrackerPose) and events[0].position == (1.0, 2.0, 3.0)


def test_tcp_stream_may_split_anywhere() -> None:
    ep = open_client()
    reports = b"".join(wire.encode_message(NOW + i, 1, 4, i, wire.POS_QUAT.pack(0, 0, float(i), 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
                       for i in range(5))
    got = []
    for i in range(len(reports)):
        got += ep.receive_tcp(reports[i:i + 1], NOW)
    assert [e.position[0] for e in got if isinstance(e, TrackerPose)] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert all(e.channel == "tcp" for e in got)


def test_velocity_report_decodes() -> None:
    ep = open_client()
    payload = wire.VELOCITY.pack(0, 0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0, 0.01)
    (ev,) = ep.receive_tcp(wire.encode_message(NOW, 2, 5, 0, payload), NOW)
    assert isinstance(ev, TrackerVelocity) and ev.sender == "pad" and ev.velocity == (0.1, 0.2, 0.3) and ev.dt_s == 0.01


def test_handshake_between_two_endpoints_describes_udp_and_answers_pings() -> None:
    client = VrpnEndpoint(tcp_only=False, udp_receive=("127.0.0.1", 50001))
    server = VrpnEndpoint(tcp_only=False, udp_receive=("127.0.0.1", 50002), senders=["cf1", "pad"])
    client.watch("cf1", NOW)
    client.start(NOW)
    server.start(NOW)
    server_events = server.receive_tcp(client.data_to_send(), NOW)
    client_events = client.receive_tcp(server.data_to_send(), NOW)
    assert SenderDescribed(1, "cf1") in client_events and UdpDescribed("127.0.0.1", 50002) in client_events
    server_events += server.receive_tcp(client.data_to_send(), NOW)
    assert UdpDescribed("127.0.0.1", 50001) in server_events and PingReceived("cf1") in server_events
    assert PongReceived("cf1") in client.receive_tcp(server.data_to_send(), NOW)
    assert client.unanswered_pings == []
    # reports now travel as UDP datagrams of whole messages, two Pos_Quat = 176 bytes
    server.send_tracker_pose(NOW, "cf1", 0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
    server.send_tracker_pose(NOW, "pad", 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    (datagram,) = server.datagrams_to_send()
    assert len(datagram) == 176 and server.data_to_send() == b""
    assert [e.sender for e in client.receive_udp(datagram, NOW)] == ["cf1", "pad"]


def test_reports_go_over_tcp_before_the_udp_description_and_always_when_tcp_only() -> None:
    for tcp_only in (False, True):
        server = VrpnEndpoint(tcp_only=tcp_only, udp_receive=("127.0.0.1", 50002), senders=["cf1"])
        server.start(NOW)
        server.receive_tcp(wire.COOKIE, NOW)
        server.data_to_send()
        server.send_tracker_pose(NOW, "cf1", 0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
        assert len(server.data_to_send()) == 88 and server.datagrams_to_send() == []


def test_unanswered_ping_is_repeated_every_second() -> None:
    client = open_client()
    client.watch("cf1", NOW)
    first = client.data_to_send()
    client.tick(NOW + 0.5)
    assert client.data_to_send() == b""
    client.tick(NOW + 1.01)
    again = client.data_to_send()
    assert len(first) >= 24 and len(again) == 24 and client.counters["pings_sent"] == 2


def test_late_registered_sender_is_described_to_an_open_peer() -> None:
    server = VrpnEndpoint(tcp_only=True, senders=["cf1"])
    server.start(NOW)
    server.receive_tcp(wire.COOKIE, NOW)
    server.data_to_send()
    server.send_tracker_pose(NOW, "pad", 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    client = open_client(peer_senders={}, peer_types={})
    events = client.receive_tcp(server.data_to_send(), NOW)
    assert events[0] == SenderDescribed(2, "pad")


def test_lob_request_parsing_follows_the_stock_server_rules() -> None:
    assert wire.encode_lob("127.0.0.1", 49921) == bytes.fromhex("3132372e302e302e312034393932310 0".replace(" ", ""))
    assert wire.decode_lob(b"127.0.0.1 49921\0") == ("127.0.0.1", 49921)
    for bad in (b"127.0.0.1 80\0", b"evil-host 5000\0", b"no port\0", b"\xff\xfe 5000", b""):
        with pytest.raises(wire.WireError):
            wire.decode_lob(bad)


def test_names_over_95_characters_are_refused() -> None:
    wire.encode_name("x" * 95)
    with pytest.raises(wire.WireError):
        wire.encode_name("x" * 96)
    ep = open_client()
    long_payload = struct.pack("!i", 120) + b"y" * 120
    events = ep.receive_tcp(wire.encode_message(NOW, 9, wire.SENDER_DESCRIPTION, 0, long_payload), NOW)
    assert isinstance(events[0], BadMessage) and 9 not in ep.peer_senders


def test_wrong_pos_quat_length_is_counted_not_used() -> None:
    ep = open_client()
    events = ep.receive_udp(wire.encode_message(NOW, 1, 4, 0, b"\0" * 56), NOW)
    assert isinstance(events[0], BadMessage) and "56 bytes" in events[0].reason
    assert ep.counters["bad_messages"] == 1


def test_absurd_tcp_length_closes_instead_of_buffering() -> None:
    ep = open_client()
    header = wire.HEADER.pack(0x7FFFFFF0, 0, 0, 1, 4, 0)
    events = ep.receive_tcp(header + b"\0" * 1000, NOW)
    assert ep.state is State.CLOSED and isinstance(events[-1], ConnectionBroken)
    assert "resynchronised" in events[-1].reason
    assert ep.receive_tcp(b"\0" * 100_000, NOW) == []


def test_system_messages_over_udp_cannot_rename_senders() -> None:
    ep = open_client()
    spoof = describe(1, wire.SENDER_DESCRIPTION, "evil")
    events = ep.receive_udp(spoof, NOW)
    assert isinstance(events[0], BadMessage) and ep.peer_senders[1] == "cf1"


# --- fuzzing ---------------------------------------------------------------------------------
def _message_strategy() -> st.SearchStrategy[bytes]:
    """Plausible-looking messages with random ids, lengths and payloads (often inconsistent)."""
    return st.builds(
        lambda length, sender, type_id, payload, pad: (
            wire.HEADER.pack(length & 0xFFFFFFFF, 0, 0, sender, type_id, 0) + payload + pad),
        st.one_of(st.integers(0, 200), st.just(24 + 64), st.integers(0, 2**32 - 1)),
        st.integers(-10, 10),
        st.integers(-6, 20),
        st.binary(max_size=120),
        st.binary(max_size=7))


fuzz_settings = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@fuzz_settings
@given(st.lists(st.one_of(_message_strategy(), st.binary(max_size=64)), max_size=12), st.integers(1, 50))
def test_fuzzed_tcp_stream_never_raises_and_stays_bounded(chunks: list[bytes], split: int) -> None:
    ep = open_client()
    stream = b"".join(chunks)
    for i in range(0, len(stream), split):
        for ev in ep.receive_tcp(stream[i:i + split], NOW):
            assert not isinstance(ev, Exception)
        assert len(ep._rx) <= wire.MAX_MESSAGE_SIZE + wire.ALIGNMENT
    ep.tick(NOW + 5)
    assert len(ep.peer_senders) <= 4096


@fuzz_settings
@given(st.lists(st.one_of(_message_strategy(), st.binary(max_size=64)), max_size=8))
def test_fuzzed_datagrams_never_raise_and_bad_ones_are_counted(parts: list[bytes]) -> None:
    ep = open_client()
    datagram = b"".join(parts)
    events = ep.receive_udp(datagram, NOW)
    bad = [e for e in events if isinstance(e, BadMessage)]
    assert ep.counters["bad_messages"] == len(bad)
    for ev in events:
        if isinstance(ev, TrackerPose):
            assert ev.sender in ("cf1", "pad") and len(ev.orientation) == 4


@fuzz_settings
@given(st.binary(min_size=1, max_size=300))
def test_truncated_valid_datagram_is_reported_bad(cut_noise: bytes) -> None:
    ep = open_client()
    cut = 1 + cut_noise[0] % (len(CAPTURED_DATAGRAM) - 1)
    if cut in (88,):
        return
    events = ep.receive_udp(CAPTURED_DATAGRAM[:cut], NOW)
    assert any(isinstance(e, BadMessage) for e in events)
    assert sum(isinstance(e, TrackerPose) for e in events) == (1 if cut > 88 else 0)


@fuzz_settings
@given(st.integers(1, 10_000))
def test_many_descriptions_are_capped(count: int) -> None:
    ep = VrpnEndpoint(tcp_only=True, max_peer_names=64)
    ep.receive_tcp(wire.COOKIE, NOW)
    data = b"".join(describe(i, wire.SENDER_DESCRIPTION, f"s{i}") for i in range(min(count, 200)))
    ep.receive_tcp(data, NOW)
    assert len(ep.peer_senders) == min(count, 200, 64)

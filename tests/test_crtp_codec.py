"""The simulated Crazyflie's CRTP layer, sans-I/O: byte-exact answers cflib depends on.

A minimal fake backend records the commands; the real FirmwareEmulator is exercised through cflib
in test_crtp_sim.py.
"""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lander_hil.firmware.params import PARAMS, ParamError
from lander_hil.protocols.crtp import codec as c
from lander_hil.protocols.crtp.codec import Port
from lander_hil.protocols.crtp.simulated_crazyflie import SimulatedCrazyflie
from lander_hil.protocols.crtp.toc import TocError, build_log_toc

from crtp_harness import FakeFirmware


def up(port, channel, *parts) -> bytes:
    return c.encode_uplink(port, channel, *parts)


@pytest.fixture
def sim() -> SimulatedCrazyflie:
    return SimulatedCrazyflie(FakeFirmware())


def test_connect_sequence_answers_exactly_what_cflib_decodes(sim):
    (src,) = sim.receive_datagram(up(Port.LINK, 1, 0), 0.0)
    assert src[0] == 0xF1 and len(src) == 31 and src[1:19] == b"Bitcraze Crazyflie"
    (ver,) = sim.receive_datagram(up(Port.PLATFORM, 1, 0), 0.0)
    assert ver == bytes((0xD1, 0, 12, 0, 0, 0))
    (reset,) = sim.receive_datagram(up(Port.LOGGING, 1, c.LOG_RESET), 0.0)
    assert reset[0] == 0x51 and reset[1] == 5 and reset[3] == 0
    (info,) = sim.receive_datagram(up(Port.LOGGING, 0, 3), 0.0)
    _, count, crc, blocks, ops = c.LOG_TOC_INFO_V2.unpack(info[1:])
    assert (count, blocks, ops) == (len(FakeFirmware.LOG_VARIABLES), 16, 128)   # every variable it serves
    (item,) = sim.receive_datagram(up(Port.LOGGING, 0, 2, struct.pack("<H", 4)), 0.0)
    assert item[1:] == b"\x02\x04\x00\x02supervisor\x00info\x00"
    (mem,) = sim.receive_datagram(up(Port.MEM, 0, 1), 0.0)
    assert mem == bytes((0x40, 1, 0))
    (pinfo,) = sim.receive_datagram(up(Port.PARAM, 0, 3), 0.0)
    _, pcount, pcrc = c.PARAM_TOC_INFO_V2.unpack(pinfo[1:])
    assert pcount == len(PARAMS) and pcrc != crc
    (pitem,) = sim.receive_datagram(up(Port.PARAM, 0, 2, struct.pack("<H", 0)), 0.0)
    assert pitem[1:] == b"\x02\x00\x00\x08stabilizer\x00estimator\x00"
    assert all(not (b & 0x10) for b in (e.type_byte for e in sim.param_toc.entries))


def test_echo_is_verbatim_and_null_probe_is_answered(sim):
    ping = up(Port.LINK, 0, 0, struct.pack("<d", 1234.5))
    assert sim.receive_datagram(ping, 0.0) == [bytes((0xF0,)) + ping[1:]]
    assert sim.receive_datagram(b"\xff", 0.0) == [b"\xf3"]


def test_param_read_and_write_echo_with_the_value_the_drone_kept(sim):
    ident = sim.param_toc.by_name("stabilizer.estimator").ident
    (r,) = sim.receive_datagram(up(Port.PARAM, 1, struct.pack("<H", ident)), 0.0)
    assert r[1:] == struct.pack("<HBB", ident, 0, 0)
    (w,) = sim.receive_datagram(up(Port.PARAM, 2, struct.pack("<HB", ident, 2)), 0.0)
    assert w[1:] == struct.pack("<HB", ident, 2) and sim.backend.params["stabilizer.estimator"] == 2
    # out of range: refused by the param table, and the echo says what the drone really has
    (w,) = sim.receive_datagram(up(Port.PARAM, 2, struct.pack("<HB", ident, 9)), 0.0)
    assert w[1:] == struct.pack("<HB", ident, 2) and sim.stats.refused == 1
    xkp = sim.param_toc.by_name("posCtlPid.xKp").ident
    (w,) = sim.receive_datagram(up(Port.PARAM, 2, struct.pack("<Hf", xkp, 1.25)), 0.0)
    assert struct.unpack("<f", w[3:]) == (1.25,)
    (bad,) = sim.receive_datagram(up(Port.PARAM, 1, struct.pack("<H", 999)), 0.0)
    assert bad[1:] == struct.pack("<HB", 999, 2)


def test_param_misc_requests_are_always_answered(sim):
    ident = sim.param_toc.by_name("locSrv.extPosStdDev").ident
    for cmd in (c.MISC_GET_EXTENDED_TYPE_V2, c.MISC_GET_DEFAULT_VALUE_V2, c.MISC_PERSISTENT_STORE):
        (a,) = sim.receive_datagram(up(Port.PARAM, 3, struct.pack("<BH", cmd, ident)), 0.0)
        assert a[1:4] == struct.pack("<BH", cmd, ident)
    (d,) = sim.receive_datagram(up(Port.PARAM, 3, struct.pack("<BH", 8, ident)), 0.0)
    assert d[4] == 0 and struct.unpack("<f", d[5:])[0] == pytest.approx(0.01)
    (n,) = sim.receive_datagram(up(Port.PARAM, 3, 0, b"stabilizer\0controller\0", 0x08, 1), 0.0)
    assert n[-1] == 0 and sim.backend.params["stabilizer.controller"] == 1
    (n,) = sim.receive_datagram(up(Port.PARAM, 3, 0, b"nope\0nothing\0", 0x08, 1), 0.0)
    assert n[-1] == c.Errno.ENOENT


def _create(sim, block, *ops, cmd=c.LOG_CREATE_BLOCK_V2):
    body = b"".join(struct.pack("<BH", t, i) for t, i in ops)
    (a,) = sim.receive_datagram(up(Port.LOGGING, 1, cmd, block, body), 0.0)
    return a[3]


def test_log_blocks_stream_at_their_period_with_firmware_errors(sim):
    x, vbat, info = (sim.log_toc.by_name(n).ident for n in
                     ("stateEstimate.x", "pm.vbat", "supervisor.info"))
    assert _create(sim, 1, (0x77, x), (0x77, vbat), (0x22, info)) == 0
    assert _create(sim, 1, (0x77, x)) == c.Errno.EEXIST
    assert _create(sim, 2, (0x77, 200)) == c.Errno.ENOENT
    assert _create(sim, 3, *[(0x77, x)] * 7) == c.Errno.E2BIG         # 28 bytes > 26
    assert _create(sim, 9, (0x77, x), cmd=c.LOG_APPEND_BLOCK_V2) == c.Errno.ENOENT
    (s,) = sim.receive_datagram(up(Port.LOGGING, 1, c.LOG_START, 1, 10), 1.0)   # 100 ms
    assert s[1:] == bytes((3, 1, 0))
    assert sim.due_log_packets(1.05) == []
    (pkt,) = sim.due_log_packets(1.1)
    assert pkt[0] == 0x52 and pkt[1] == 1
    stamp = int.from_bytes(pkt[2:5], "little")
    vals = struct.unpack("<ffH", pkt[5:])
    assert stamp == 1100 and vals[0] == 1.5 and vals[1] == pytest.approx(4.1) and vals[2] == 0x020E
    assert len(sim.due_log_packets(1.35)) == 1                          # late: no burst
    (s,) = sim.receive_datagram(up(Port.LOGGING, 1, c.LOG_STOP, 1), 1.4)
    assert s[3] == 0 and sim.due_log_packets(2.0) == []
    (s,) = sim.receive_datagram(up(Port.LOGGING, 1, c.LOG_START, 7, 10), 1.4)
    assert s[3] == c.Errno.ENOENT


def test_log_reset_stops_every_stream_of_an_earlier_session(sim):
    x = sim.log_toc.by_name("stateEstimate.x").ident
    _create(sim, 1, (0x77, x))
    sim.receive_datagram(up(Port.LOGGING, 1, c.LOG_START, 1, 1), 0.0)
    assert sim.running_log_blocks == 1
    sim.receive_datagram(up(Port.LOGGING, 1, c.LOG_RESET), 0.5)
    assert sim.running_log_blocks == 0 and sim.due_log_packets(5.0) == []
    assert _create(sim, 1, (0x77, x)) == 0                              # id reusable


def test_out_of_blocks_is_enomem(sim):
    x = sim.log_toc.by_name("stateEstimate.x").ident
    assert all(_create(sim, i, (0x77, x)) == 0 for i in range(1, 17))
    assert _create(sim, 17, (0x77, x)) == c.Errno.ENOMEM


def test_fetch_type_conversion_follows_the_request(sim):
    z = sim.log_toc.by_name("stateEstimate.z").ident
    _create(sim, 1, (0x78, z), (0x75, z))                # fp16 and int16 fetch of a float
    sim.receive_datagram(up(Port.LOGGING, 1, c.LOG_START_V2, struct.pack("<BH", 1, 20)), 0.0)
    (pkt,) = sim.due_log_packets(0.02)
    fp16, i16 = struct.unpack("<eh", pkt[5:])
    assert fp16 == pytest.approx(0.25) and i16 == 0


def test_commands_reach_the_firmware_with_units_kept(sim):
    sim.receive_datagram(c.encode_position_setpoint(0.5, -0.2, 1.0, 90.0), 3.0)
    sim.receive_datagram(up(Port.GENERIC_COMMANDER, 0, 0), 3.1)
    sim.receive_datagram(up(Port.GENERIC_COMMANDER, 0, 10, c.FOUR_FLOATS.pack(.1, .2, 30, .4)), 3.2)
    sim.receive_datagram(up(Port.GENERIC_COMMANDER, 0, 8, c.FOUR_FLOATS.pack(1, 2, 3, 4)), 3.3)
    sim.receive_datagram(up(Port.GENERIC_COMMANDER, 1, 0, struct.pack("<I", 100)), 3.4)
    sim.receive_datagram(up(Port.COMMANDER, 0, c.RPYT_SETPOINT.pack(0, 0, 0, 0)), 3.5)
    sim.receive_datagram(c.encode_ext_pose(1, 2, 3, 0, 0, 0, 1), 3.6)
    sim.receive_datagram(up(Port.LOCALIZATION, 0, c.EXT_POSITION.pack(1, 2, 3)), 3.7)
    sim.receive_datagram(up(Port.SUPERVISOR, 1, 4), 3.8)
    sim.receive_datagram(up(Port.SUPERVISOR, 1, 3), 3.9)
    names = [call[0] for call in sim.backend.calls]
    assert names == ["command_position", "command_stop", "command_hover", "command_velocity_world",
                     "notify_setpoint_stop", "command_rpyt", "external_pose", "external_position",
                     "emergency_stop_watchdog", "emergency_stop"]
    assert sim.backend.calls[0] == ("command_position", 3.0, 0.5, pytest.approx(-0.2), 1.0, 90.0)
    assert sim.backend.calls[6][2:] == ((1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
    assert sim.last_setpoint_at == 3.5


def test_high_level_commands_are_answered_and_decoded(sim):
    (a,) = sim.receive_datagram(up(Port.HIGH_LEVEL, 0, 7, c.HL_TAKEOFF_LAND_2.pack(0, .5, 0, 1, 2.0)), 1.0)
    assert a == bytes((0x80, 7, 0, 0, 0))
    sim.receive_datagram(up(Port.HIGH_LEVEL, 0, 12, c.HL_GO_TO_2_REQUEST.pack(0, 1, 0, 1, 2, 3, .5, 4)), 2.0)
    sim.receive_datagram(up(Port.HIGH_LEVEL, 0, 8, c.HL_TAKEOFF_LAND_2.pack(0, 0, 0, 1, 2.0)), 3.0)
    sim.receive_datagram(up(Port.HIGH_LEVEL, 0, 3, 0), 4.0)
    (unknown,) = sim.receive_datagram(up(Port.HIGH_LEVEL, 0, 42), 5.0)
    assert unknown[-1] == c.Errno.ENOEXEC
    assert sim.backend.calls == [("hl_takeoff", 1.0, pytest.approx(.5), 2.0, None),
                                 ("hl_go_to", 2.0, 1, 2, 3, .5, 4, True),
                                 ("hl_land", 3.0, 0, 2.0, None), ("hl_stop", 4.0)]


def test_supervisor_bitfield_and_arming_answers(sim):
    (bits,) = sim.receive_datagram(up(Port.SUPERVISOR, 0, 0x0C), 0.0)
    assert bits == bytes((0x90, 0x8C)) + struct.pack("<H", 0x020E)
    (armed,) = sim.receive_datagram(up(Port.SUPERVISOR, 1, 1, 1), 0.0)
    assert armed == bytes((0x91, 0x81, 1, 1))                 # 0x020E has the armed bit
    (can_fly,) = sim.receive_datagram(up(Port.SUPERVISOR, 0, 4), 0.0)   # bit 3
    assert can_fly == bytes((0x90, 0x84, 1))


def test_garbage_and_truncated_packets_are_counted_not_raised(sim):
    for junk in (b"", b"\x7c", b"\x7c\x07\x00", b"\x2d\x01", bytes(40), b"\x6d\x08" + bytes(5),
                 b"\x5d\x06\x01\x77", b"\x8c\x07\x00"):
        assert sim.receive_datagram(junk, 0.0) == []
    assert sim.stats.malformed == 8 and sim.stats.internal_errors == 0
    assert sim.backend.calls == []


def test_toc_rejects_names_the_firmware_cannot_carry():
    with pytest.raises(TocError, match="26"):
        build_log_toc({"averyveryverylonggroup.andalongname": "float"})
    with pytest.raises(TocError, match="known types"):
        build_log_toc({"pm.vbat": "double"})


def test_fake_backend_refuses_like_the_param_table():
    with pytest.raises(ParamError):
        FakeFirmware().set_param("stabilizer.estimator", 7)


@settings(max_examples=400, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=48), max_size=30))
def test_fuzzed_datagrams_never_stop_the_decoder(datagrams):
    sim = SimulatedCrazyflie(FakeFirmware())
    for i, d in enumerate(datagrams):
        for reply in sim.receive_datagram(d, i * 0.01):
            assert 1 <= len(reply) <= 31
        for reply in sim.due_log_packets(i * 0.01):
            assert 1 <= len(reply) <= 31
    assert sim.stats.internal_errors == 0, sim.stats.last_problem
    (src,) = sim.receive_datagram(b"\xfd\x00", 1.0)            # still answers a connect
    assert src[1:19] == c.LINK_SOURCE_MAGIC


@settings(max_examples=300, deadline=None)
@given(port=st.sampled_from([2, 3, 5, 6, 7, 8, 9, 13, 15]), channel=st.integers(0, 3),
       payload=st.binary(max_size=30))
def test_fuzzed_valid_headers_with_random_payloads(port, channel, payload):
    sim = SimulatedCrazyflie(FakeFirmware())
    replies = sim.receive_datagram(c.build_datagram(port, channel, payload, uplink=True), 0.0)
    replies += sim.due_log_packets(10.0)
    assert all(1 <= len(r) <= 31 for r in replies)
    assert sim.stats.internal_errors == 0, sim.stats.last_problem

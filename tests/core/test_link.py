"""The sans-I/O motor-link protocol: bytes and times in, bytes and events out, no event loop."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from roverd.core.link import (
    BoardStopped,
    FirmwareIdentified,
    LinkLost,
    LinkTiming,
    MotorProtocol,
    Rejected,
    Replied,
    Unexpected,
    encode_drive,
    version_compatible,
)
from roverd.errors import InputError

TIMING = LinkTiming(
    heartbeat_s=0.1, reply_timeout_s=0.3, probe_interval_s=1.0, handshake_timeout_s=3.0, max_outstanding=4
)


def ready_protocol(now: float = 0.0) -> MotorProtocol:
    protocol = MotorProtocol(TIMING)
    protocol.connection_made(now)
    assert protocol.data_to_send() == b"\n?\n"
    events = protocol.feed(b"roverd-motor 1.0.0\n", now + 0.01)
    assert events == [FirmwareIdentified("1.0.0", True)]
    assert protocol.ready
    return protocol


def test_encode_drive_checks_range_and_type() -> None:
    assert encode_drive(100, -100) == b"D100,-100\n"
    assert encode_drive(-255, 255) == b"D-255,255\n"
    for left, right in [(256, 0), (0, -256), (1.5, 0), (True, 0)]:
        with pytest.raises(InputError, match="speed must be"):
            encode_drive(left, right)  # type: ignore[arg-type]


def test_version_compatibility_is_the_major_number() -> None:
    assert version_compatible("1.0.0") and version_compatible("1.7")
    assert not version_compatible("2.0.0") and not version_compatible("x")


def test_handshake_retries_through_bootloader_noise_then_gives_up() -> None:
    protocol = MotorProtocol(TIMING)
    protocol.connection_made(0.0)
    assert protocol.data_to_send() == b"\n?\n"
    assert protocol.drive(10, 10, 0.1) is False  # not ready: dropped
    assert protocol.data_to_send() == b""
    assert protocol.feed(b"\xff\x00garbage\n", 0.2) == [Unexpected("\ufffd\x00garbage")]
    assert protocol.next_deadline() == pytest.approx(0.3)
    assert protocol.tick(0.3) == []
    assert protocol.data_to_send() == b"\n?\n"  # asked again
    for now in (0.6, 0.9, 1.2, 1.5, 1.8, 2.1, 2.4, 2.7):
        protocol.tick(now)
    [lost] = protocol.tick(3.0)
    assert isinstance(lost, LinkLost) and "within 3 s" in lost.reason
    assert not protocol.ready and protocol.next_deadline() is None


def test_incompatible_firmware_loses_the_link_with_the_fix() -> None:
    protocol = MotorProtocol(TIMING)
    protocol.connection_made(0.0)
    events = protocol.feed(b"roverd-motor 2.1.0\n", 0.05)
    assert events[0] == FirmwareIdentified("2.1.0", False)
    assert isinstance(events[1], LinkLost) and "roverd firmware flash" in events[1].reason


def test_drive_replies_match_lines_in_order() -> None:
    protocol = ready_protocol()
    assert protocol.drive(100, -100, 1.0)
    assert protocol.data_to_send() == b"D100,-100\n"
    assert protocol.outstanding == 1
    assert protocol.feed(b"o", 1.001) == []
    [replied] = protocol.feed(b"k\r\n", 1.004)
    assert isinstance(replied, Replied) and (replied.line, replied.reply) == ("D100,-100", "ok")
    assert replied.rtt == pytest.approx(0.004)
    assert protocol.stop(1.01)
    assert protocol.data_to_send() == b"S\n"
    assert protocol.feed(b"err range\n", 1.02) == [Rejected("S", "range")]
    assert protocol.feed(b"ok\n", 1.03) == [Unexpected("ok")]  # answers nothing sent


def test_heartbeat_is_due_every_100_ms_while_driving_only() -> None:
    protocol = ready_protocol()
    protocol.drive(50, 60, 1.0)
    protocol.data_to_send()
    protocol.feed(b"ok\n", 1.002)
    assert protocol.next_deadline() == pytest.approx(1.1)
    assert protocol.tick(1.05) == [] and protocol.data_to_send() == b""
    protocol.tick(1.1)
    assert protocol.data_to_send() == b"D50,60\n"
    protocol.feed(b"ok\n", 1.102)
    # The same speeds again within a heartbeat are not resent.
    assert protocol.drive(50, 60, 1.15) and protocol.data_to_send() == b""
    protocol.stop(1.16)
    assert protocol.data_to_send() == b"S\n"
    protocol.feed(b"ok\n", 1.162)
    protocol.tick(1.3)
    assert protocol.data_to_send() == b""  # idle: no heartbeat
    assert protocol.next_deadline() == pytest.approx(2.16)  # idle probe
    protocol.tick(2.16)
    assert protocol.data_to_send() == b"?\n"


def test_no_reply_in_time_declares_the_link_lost() -> None:
    protocol = ready_protocol()
    protocol.drive(100, 100, 1.0)
    protocol.data_to_send()
    assert protocol.next_deadline() == pytest.approx(1.1)
    protocol.tick(1.1)  # heartbeat goes out although the first is unanswered
    assert protocol.data_to_send() == b"D100,100\n"
    assert protocol.tick(1.29) == []
    [lost] = protocol.tick(1.3)
    assert lost == LinkLost("no reply to 'D100,100' within 0.3 s")
    assert protocol.target == (0, 0) and not protocol.ready
    assert protocol.feed(b"ok\n", 1.31) == []  # a dead connection hears nothing


def test_outstanding_lines_are_bounded_and_the_newest_speed_wins() -> None:
    protocol = ready_protocol()
    for i in range(4):
        protocol.drive(10 + i, 0, 1.0 + i * 0.01)
    assert protocol.data_to_send().count(b"\n") == 4
    protocol.drive(99, -99, 1.05)
    protocol.drive(98, -98, 1.06)
    assert protocol.data_to_send() == b""  # four lines in flight already
    assert protocol.next_deadline() == pytest.approx(1.3)  # only the reply deadline
    protocol.feed(b"ok\n", 1.07)
    protocol.tick(1.07)
    assert protocol.data_to_send() == b"D98,-98\n"


def test_board_stops_and_resets_need_a_fresh_command() -> None:
    protocol = ready_protocol()
    protocol.drive(70, 70, 1.0)
    protocol.data_to_send()
    assert protocol.feed(b"ok\nstop\n", 1.6)[1] == BoardStopped("watchdog")
    assert protocol.target == (0, 0)
    protocol.tick(1.8)
    assert protocol.data_to_send() == b""  # no heartbeat revives the motors
    protocol.drive(70, 70, 2.0)
    protocol.data_to_send()
    assert protocol.feed(b"boot\n", 2.01) == [BoardStopped("boot")]
    assert protocol.outstanding == 0 and protocol.target == (0, 0)


def test_emergency_stop_goes_first_and_voids_unanswered_lines() -> None:
    protocol = ready_protocol()
    protocol.drive(30, 30, 1.0)
    protocol.emergency_stop(1.001)
    assert protocol.data_to_send() == b"!D30,30\n"
    assert protocol.target == (0, 0)
    assert protocol.next_deadline() == pytest.approx(1.3)
    assert protocol.feed(b"estop\n", 1.002) == [BoardStopped("estop")]
    assert protocol.outstanding == 0
    protocol.tick(1.2)
    assert protocol.data_to_send() == b""
    protocol.emergency_stop(2.0)
    protocol.data_to_send()
    [lost] = protocol.tick(2.31)
    assert isinstance(lost, LinkLost) and "estop" in lost.reason


def test_overlong_replies_are_dropped_whole() -> None:
    protocol = ready_protocol()
    events = protocol.feed(b"x" * 500 + b"\n", 1.0)
    assert events == [Unexpected("reply longer than 128 bytes dropped")]
    protocol.drive(1, 1, 1.1)
    protocol.data_to_send()
    assert isinstance(protocol.feed(b"ok\n", 1.11)[0], Replied)


def test_timing_rejects_a_heartbeat_slower_than_the_firmware_watchdog() -> None:
    with pytest.raises(ValidationError, match=r"heartbeat_s\n.*less than or equal to 0\.45"):
        LinkTiming(heartbeat_s=0.5)
    with pytest.raises(ValidationError, match="max_outstanding"):
        LinkTiming(max_outstanding=9)

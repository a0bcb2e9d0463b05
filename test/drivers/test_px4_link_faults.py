"""The link with a PX4 that misbehaves or is not alone, against the scripted fake autopilot of
test_px4_link.py (loopback UDP): PX4's multi-part STATUSTEXT joined, only the configured
autopilot obeyed, flight_mode() and mode_changes, battery_low, the signing key and timestamp
rules; and the MAVLink helpers behind them (PX4's chunking, the assembler, the timestamp file,
the signature check) against oracles written out here."""

# ruff: noqa: F811  (the fixtures imported from test_px4_link are arguments of the tests here)

from __future__ import annotations

import logging
import os
import stat
import time

import pytest
from test_px4_link import (  # the fake autopilot and its fixtures (test/drivers is on sys.path)
    LEVEL,
    FakeAutopilot,
    feeding,
    linked,  # noqa: F401  (a fixture)
    loopback_udpout,
    make_fake,  # noqa: F401  (a fixture)
    make_link,  # noqa: F401  (a fixture)
    udp_port,  # noqa: F401  (a fixture)
    wait_until,
    write_key,
)

from aerial_manip_ros.drivers import px4_link
from aerial_manip_ros.drivers.mavlink_util import (
    SIGNING_TIMESTAMP_MAX,
    SigningKeyError,
    SigningTimestampError,
    StatusTextAssembler,
    initial_signing_timestamp,
    install_signature_check,
    load_signing_key,
    mavlink,
    read_signing_timestamp,
    signing_timestamp_now,
    statustext_chunks,
    write_signing_timestamp,
)
from aerial_manip_ros.drivers.px4_link import Px4CommandError, Px4LinkError

pytestmark = pytest.mark.flaky(reruns=2)

LINK_LOGGER = "aerial_manip_ros.drivers.px4_link"
ISSUE_TEXT = "Preflight Fail: resolve the reported failures first"  # 51 bytes: "…firs" + "t"


# --- PX4's chunks and their assembly (no link) --------------------------------------------------

def px4_split(text: bytes) -> list[bytes]:
    """The loop of PX4's streams/STATUSTEXT.hpp, written out: 50-byte chunks while text is left,
    stopping after the chunk that holds the rest (so a text of 50·k bytes has no end marker)."""
    chunks = []
    while len(text) > 0:
        chunks.append(text[:50])
        if len(text) <= 50:
            break
        text = text[50:]
    return chunks


@pytest.mark.parametrize("n", [0, 1, 49, 50, 51, 99, 100, 101, 126])
def test_chunks_are_px4s(n):
    text = "".join(chr(ord("a") + i % 26) for i in range(n))
    assert statustext_chunks(text) == px4_split(text.encode())


def test_chunks_stop_at_px4s_126_bytes_and_at_a_character_boundary():
    assert statustext_chunks("x" * 200) == px4_split(b"x" * 126)
    text = "a" + "é" * 63  # 127 bytes: the 126-byte cut falls inside the last é
    chunks = statustext_chunks(text)
    assert b"".join(chunks) == ("a" + "é" * 62).encode() and len(b"".join(chunks)) == 125
    assert [len(c) for c in chunks] == [50, 50, 25]


def assemble(assembler, chunks, text_id, now=0.0, severity=4):
    out = []
    for seq, chunk in enumerate(chunks):
        out += assembler.add(severity, chunk.ljust(50, b"\0") if len(chunk) < 50 else chunk,
                             text_id, seq, now)
    return out


def test_the_issues_two_chunks_make_one_text_and_utf8_split_across_chunks_survives():
    a = StatusTextAssembler(0.5)
    out = assemble(a, px4_split(ISSUE_TEXT.encode()), 7)
    assert [(t.text, t.complete, t.chunks) for t in out] == [(ISSUE_TEXT, True, 2)]
    degrees = "ESC 3 temperature high:".ljust(49, ".") + "°C 91 over the limit of 85 °C"
    data = degrees.encode()
    assert data[49:51] == "°".encode()  # the ° is cut by the chunk boundary
    out = assemble(a, px4_split(data), 8)
    assert [t.text for t in out] == [degrees]


def test_single_chunks_id_zero_and_a_full_text_without_end():
    a = StatusTextAssembler(0.5)
    assert [t.text for t in a.add(6, b"short".ljust(50, b"\0"), 0, 0, 0.0)] == ["short"]
    assert [t.text for t in a.add(6, b"also short", 3, 0, 0.0)] == ["also short"]
    full = b"f" * 50  # PX4 sends a 50-byte text as one full chunk: its end is not marked
    assert a.add(4, full, 4, 0, 1.0) == []
    assert a.pending_text() == "f" * 50
    assert a.expire(1.4) == []  # not yet 0.5 s
    [text] = a.expire(1.5)
    assert (text.text, text.complete) == ("f" * 50, False)
    assert a.pending_text() is None


def test_a_missing_chunk_is_marked_and_a_new_text_flushes_the_pending_one():
    a = StatusTextAssembler(0.5)
    chunks = px4_split(b"x" * 50 + b"y" * 50 + b"z" * 10)
    assert a.add(4, chunks[0], 9, 0, 0.0) == []
    [text] = a.add(4, chunks[2], 9, 2, 0.0)  # chunk 1 lost
    assert (text.text, text.complete) == ("x" * 50 + "…" + "z" * 10, False)
    assert a.add(4, b"a" * 50, 10, 0, 0.0) == []
    [flushed, new] = a.add(3, b"next", 11, 0, 0.1)  # another id: the pending text is given out
    assert (flushed.text, flushed.complete) == ("a" * 50, False)
    assert (new.text, new.severity, new.complete) == ("next", 3, True)
    assert a.add(4, b"b" * 50, 12, 0, 0.0) == []
    [restart] = a.add(4, b"b" * 50, 12, 0, 0.0)  # chunk 0 again: a new text with that id
    assert (restart.text, restart.complete) == ("b" * 50, False)


# --- the signing timestamp file and the signature check (no link) --------------------------------

def test_timestamp_file_roundtrip_private_and_atomic(tmp_path):
    path = str(tmp_path / "key.timestamp")
    assert read_signing_timestamp(path) is None
    write_signing_timestamp(path, 123456789)
    assert read_signing_timestamp(path) == 123456789
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert os.listdir(tmp_path) == ["key.timestamp"]  # no temporary file left
    target = tmp_path / "elsewhere"
    target.write_text("1\n")
    os.unlink(path)
    os.symlink(target, path)
    write_signing_timestamp(path, 42)  # replaces the link, does not write through it
    assert not os.path.islink(path) and target.read_text() == "1\n"
    assert read_signing_timestamp(path) == 42


@pytest.mark.parametrize("content", [b"", b"abc\n", b"-5\n", b"1.5\n", b"12 34\n",
                                     str(SIGNING_TIMESTAMP_MAX + 1).encode()])
def test_a_corrupt_timestamp_file_is_refused_naming_it(tmp_path, content):
    path = tmp_path / "key.timestamp"
    path.write_bytes(content)
    os.chmod(path, 0o600)
    with pytest.raises(SigningTimestampError, match=f"{path}.*holds"):
        read_signing_timestamp(str(path))


def test_a_timestamp_file_others_may_write_or_a_symlink_is_refused(tmp_path):
    path = tmp_path / "key.timestamp"
    path.write_text("5\n")
    os.chmod(path, 0o622)
    with pytest.raises(SigningTimestampError, match="mode 0622"):
        read_signing_timestamp(str(path))
    os.chmod(path, 0o644)  # readable by others is fine: it is no secret
    assert read_signing_timestamp(str(path)) == 5
    link = tmp_path / "link.timestamp"
    link.symlink_to(path)
    with pytest.raises(SigningTimestampError, match="symbolic link"):
        read_signing_timestamp(str(link))


def test_initial_timestamp_is_max_of_stored_plus_one_and_the_clock():
    now = signing_timestamp_now()
    assert abs(now - (time.time() - 1420070400) * 1e5) < 1e5  # 10 µs units since 2015
    assert initial_signing_timestamp(None, now) == now
    assert initial_signing_timestamp(now - 10, now) == now
    assert initial_signing_timestamp(now + 10, now) == now + 11


def signed_frame(mav, thrust: float) -> bytes:
    return bytes(mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0,
                                                thrust).pack(mav))


def receiver(key: bytes, *, fixed: bool):
    rx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx.signing.secret_key = key
    rx.signing.timestamp = signing_timestamp_now()
    return rx, install_signature_check(rx) if fixed else None


def sender(key: bytes, timestamp: int):
    tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    tx.signing.secret_key, tx.signing.sign_outgoing = key, True
    tx.signing.link_id, tx.signing.timestamp = 1, timestamp
    return tx


def accepts(rx, frame: bytes) -> bool:
    try:
        rx.decode(bytearray(frame))
        return True
    except mavlink.MAVError:
        return False


def test_replays_and_old_new_streams_are_refused_by_the_signature_check():
    key = os.urandom(32)
    rx, verdicts = receiver(key, fixed=True)
    tx = sender(key, signing_timestamp_now())
    first = signed_frame(tx, 0.5)
    assert accepts(rx, first) and accepts(rx, signed_frame(tx, 0.6))
    assert not accepts(rx, first)  # the same bytes again
    old = sender(key, signing_timestamp_now() - 61 * 100_000)
    old.signing.link_id = 2  # a new stream, over a minute behind the receiver
    assert not accepts(rx, signed_frame(old, 0.5))
    assert not accepts(rx, signed_frame(sender(os.urandom(32), signing_timestamp_now()), 0.5))
    assert (verdicts.accepted, verdicts.replayed, verdicts.forged) == (2, 2, 1)


def test_a_forged_frame_cannot_poison_a_stream_as_it_does_in_stock_pymavlink():
    key = os.urandom(32)
    now = signing_timestamp_now()
    forged = signed_frame(sender(os.urandom(32), 2 ** 47), 1.0)  # no key, huge timestamp
    genuine = signed_frame(sender(key, now), 0.5)
    stock, _ = receiver(key, fixed=False)
    assert not accepts(stock, forged)
    assert not accepts(stock, genuine)  # pymavlink 2.4.50 recorded the forged timestamp
    rx, verdicts = receiver(key, fixed=True)
    assert not accepts(rx, forged) and accepts(rx, genuine)
    assert (verdicts.forged, verdicts.accepted) == (1, 1)


# --- the key file ------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", [0o602, 0o660, 0o604, 0o640, 0o606])
def test_a_key_others_may_read_or_write_is_refused(tmp_path, mode):
    path = write_key(tmp_path / "key.bin", os.urandom(32), mode)
    with pytest.raises(SigningKeyError, match=f"{path}.*mode {mode:04o}"):
        load_signing_key(path)


def test_a_symlinked_directory_or_fifo_key_is_refused(tmp_path):
    real = write_key(tmp_path / "real.key", os.urandom(32))
    link = tmp_path / "link.key"
    link.symlink_to(real)
    with pytest.raises(SigningKeyError, match=f"{link}.*symbolic link"):
        load_signing_key(str(link))
    (tmp_path / "dir.key").mkdir(mode=0o700)
    with pytest.raises(SigningKeyError, match="not a regular file"):
        load_signing_key(str(tmp_path / "dir.key"))
    fifo = tmp_path / "fifo.key"
    os.mkfifo(fifo, 0o600)
    t0 = time.monotonic()
    with pytest.raises(SigningKeyError, match="not a regular file"):
        load_signing_key(str(fifo))  # no writer: a blocking open would hang here
    assert time.monotonic() - t0 < 1.0


# --- the link: multi-part STATUSTEXT ------------------------------------------------------------

def send_chunks(fake: FakeAutopilot, text: bytes, text_id: int, severity: int = 4,
                skip: tuple[int, ...] = ()) -> None:
    for seq, chunk in enumerate(px4_split(text)):
        if seq not in skip:
            fake.send(lambda mav, c=chunk, s=seq: mav.statustext_send(severity, c, text_id, s))


def test_a_multi_part_statustext_is_one_text_and_one_log_line(linked, caplog):
    link, fake = linked
    with caplog.at_level(logging.INFO, logger=LINK_LOGGER):
        send_chunks(fake, ISSUE_TEXT.encode(), 21)
        long = ("Preflight Fail: Accel Sensor 0 missing; Gyro Sensor 0 missing; Compass 0 "
                "uncalibrated; resolve the failures first")  # 113 bytes, three chunks
        send_chunks(fake, long.encode(), 22, severity=2)
        assert wait_until(lambda: len(link.state().statustexts) == 2, 1.0)
    texts = link.state().statustexts
    assert [(t.text, t.severity, t.complete) for t in texts] == [(ISSUE_TEXT, 4, True),
                                                                (long, 2, True)]
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("PX4: ")]
    assert lines == [f"PX4: {ISSUE_TEXT}", f"PX4: {long}"]


def test_a_text_whose_last_chunk_is_lost_is_recorded_incomplete_after_the_timeout(linked,
                                                                                 caplog):
    link, fake = linked
    with caplog.at_level(logging.WARNING, logger=LINK_LOGGER):
        send_chunks(fake, ISSUE_TEXT.encode(), 31, skip=(1,))
        time.sleep(0.2)
        assert link.state().statustexts == ()  # waiting for the rest
        assert wait_until(lambda: len(link.state().statustexts) == 1, 1.0)
        [text] = link.state().statustexts
        assert (text.text, text.complete) == (ISSUE_TEXT[:50], False)
        send_chunks(fake, ISSUE_TEXT.encode(), 32, skip=(1,))
        send_chunks(fake, b"Armed by external command", 33)  # a new id flushes it at once
        assert wait_until(lambda: len(link.state().statustexts) == 3, 0.3)
    assert [t.complete for t in link.state().statustexts] == [False, False, True]
    assert any("incomplete" in r.getMessage() for r in caplog.records)


def test_a_refusal_says_the_whole_chunked_reason(linked):
    link, fake = linked
    fake.responses[176] = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    fake.refusal_text = ("Switching to Offboard is currently not available: no offboard "
                         "signal for 1.0 s")  # 78 bytes: two chunks
    with feeding(link), pytest.raises(Px4CommandError) as err:
        link.start_offboard()
    assert fake.refusal_text in str(err.value)


def test_a_trailing_tab_of_px4_is_dropped(linked):
    link, fake = linked
    send_chunks(fake, b"Failsafe activated\t", 41, severity=2)
    assert wait_until(lambda: link.state().statustexts, 1.0)
    assert link.state().statustexts[0].text == "Failsafe activated"


# --- the link: the configured autopilot only ----------------------------------------------------

def test_another_autopilot_and_another_component_are_ignored_counted_and_named(
        make_link, make_fake, udp_port, caplog):
    link = make_link()
    with caplog.at_level(logging.WARNING, logger=LINK_LOGGER):
        intruder = make_fake(system_id=2)  # another vehicle's PX4, heard first
        with pytest.raises(Px4LinkError, match="HEARTBEATs ignored from sys 2 comp 1"):
            link.wait_for_autopilot(0.5)
        fake = make_fake()
        assert link.wait_for_autopilot(2.0) == (1, 1)
        intruder.set_mode(6, 0, armed=True)
        companion = loopback_udpout(udp_port, 1, 191)  # same system, another component
        try:
            for mav in (intruder.conn.mav, companion.mav):
                mav.statustext_send(2, b"Critical battery level, land now")
                mav.sys_status_send(0, 0, 0, 0, 14000, 3000, 3, 0, 0, 0, 0, 0, 0)
                mav.command_ack_send(400, 0, 0, 0, 255, 190)
                mav.heartbeat_send(13, 12, 129, 6 << 16, 4)
            time.sleep(0.3)
        finally:
            companion.close()
    state = link.state()
    assert state.autopilot == (1, 1)
    assert state.mode == "AUTO.LOITER" and not state.armed  # the fake's, not the intruders'
    assert not state.battery_low and state.battery.remaining_pct is None
    assert state.statustexts == ()
    assert state.foreign_messages >= 8
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert "system 2 component 1" in warned and "system 1 component 191" in warned
    fake.responses[400] = None  # only the intruders would answer the arm command: no ACK
    with pytest.raises(Px4CommandError, match="NO_ACK"):
        link.arm()


def test_a_foreign_sender_on_udp_gets_no_copy_of_the_stream(make_link, make_fake):
    link = make_link()
    fake = make_fake()
    intruder = make_fake(system_id=2)  # sends to our port: pymavlink would add it as a client
    assert link.wait_for_autopilot(2.0) == (1, 1)
    with feeding(link):
        t = time.monotonic()
        time.sleep(0.4)
    assert len(fake.received("SET_ATTITUDE_TARGET", t)) > 40
    assert intruder.received("SET_ATTITUDE_TARGET") == []
    assert intruder.received("HEARTBEAT", t) == []


def test_ids_zero_obey_the_first_autopilot_heard(make_link, make_fake):
    link = make_link(autopilot_system_id=0, autopilot_component_id=0)
    make_fake(system_id=7, component_id=1)
    assert link.wait_for_autopilot(2.0) == (7, 1)
    other = make_fake()  # (1, 1), heard second
    other.set_mode(6, 0, armed=True)
    time.sleep(0.3)
    state = link.state()
    assert not state.armed and state.foreign_messages > 0


# --- the link: flight_mode, mode_changes, battery_low -------------------------------------------

def test_flight_mode_and_mode_changes_follow_the_heartbeats(make_link, make_fake):
    link = make_link()
    assert link.flight_mode() == (False, "UNKNOWN(main=0, sub=0)", False)
    fake = make_fake()
    link.wait_for_autopilot(2.0)
    assert wait_until(lambda: link.flight_mode() == (False, "AUTO.LOITER", True), 1.0)
    time.sleep(0.3)  # repeated HEARTBEATs of the same state
    assert link.mode_changes == 0
    expected = 0
    for main, sub, armed, name in [(6, 0, False, "OFFBOARD"), (6, 0, True, "OFFBOARD"),
                                   (3, 0, True, "POSCTL"), (4, 6, True, "AUTO.LAND"),
                                   (4, 6, False, "AUTO.LAND")]:
        fake.set_mode(main, sub, armed=armed)
        expected += 1
        assert wait_until(lambda n=name, a=armed: link.flight_mode() == (a, n, True), 1.0)
        assert link.mode_changes == expected
    assert link.state().mode_changes == expected
    fake.heartbeats.clear()
    assert wait_until(lambda: link.flight_mode() == (False, "AUTO.LAND", False), 2.5)
    assert link.mode_changes == expected


def test_battery_low_at_the_threshold_or_on_px4s_warning(linked, make_link, make_fake):
    link, fake = linked
    for remaining, low in [(80, False), (21, False), (20, True), (35, False)]:
        fake.send(lambda mav, r=remaining: mav.sys_status_send(0, 0, 0, 0, 22000, 900, r,
                                                               0, 0, 0, 0, 0, 0))
        assert wait_until(lambda r=remaining: link.state().battery.remaining_pct == r, 1.0)
        assert link.state().battery_low is low
    send_chunks(fake, b"Battery level is shown in the OSD", 51, severity=6)  # info: no warning
    time.sleep(0.2)
    assert not link.state().battery_low
    send_chunks(fake, b"Low battery level! Return advised", 52, severity=4)
    assert wait_until(lambda: link.state().battery_low, 1.0)  # PX4's warning, at 35 %
    assert link.state().battery.remaining_pct == 35


def test_battery_low_pct_is_configurable(make_link, make_fake):
    link = make_link(battery_low_pct=40)
    fake = make_fake()
    link.wait_for_autopilot(2.0)
    fake.send(lambda mav: mav.sys_status_send(0, 0, 0, 0, 22000, 900, 35, 0, 0, 0, 0, 0, 0))
    assert wait_until(lambda: link.state().battery_low, 1.0)


# --- the link: signing timestamp across runs ----------------------------------------------------

def frame_timestamp(msg) -> int:
    return int.from_bytes(bytes(msg.get_msgbuf()[-12:-6]), "little")


def signed_run(make_link, make_fake, key_path: str, key: bytes, **options) -> list[int]:
    """Start a signed link, let it talk to a signed fake for a moment, stop it; the signing
    timestamps of the frames the fake received."""
    link = make_link(signing_key_file=key_path, **options)
    fake = make_fake(key=key)
    link.wait_for_autopilot(2.0)
    with feeding(link, LEVEL, 10.0):
        time.sleep(0.2)
    link.stop()
    fake.stop()
    frames = sorted(fake.received("HEARTBEAT") + fake.received("SET_ATTITUDE_TARGET"),
                    key=lambda item: item[0])
    return [frame_timestamp(m) for _, m in frames if m.get_signed()]


def test_the_signing_timestamp_persists_and_increases_strictly_across_runs(make_link, make_fake,
                                                                           tmp_path):
    key = os.urandom(32)
    path = write_key(tmp_path / "gcs.key", key)
    stamp = tmp_path / "gcs.key.timestamp"
    ahead = signing_timestamp_now() + 3600 * 100_000  # stored by a run with a clock 1 h ahead
    stamp.write_text(f"{ahead}\n")
    os.chmod(stamp, 0o600)
    first = signed_run(make_link, make_fake, path, key)
    stored1 = read_signing_timestamp(str(stamp))
    second = signed_run(make_link, make_fake, path, key)
    stored2 = read_signing_timestamp(str(stamp))
    assert first and second
    assert ahead < min(first) and first == sorted(first) and max(first) < stored1
    assert stored1 < min(second) and max(second) < stored2  # strictly above the last run
    assert stat.S_IMODE(stamp.stat().st_mode) == 0o600


def test_a_configured_timestamp_file_is_used(make_link, tmp_path):
    path = write_key(tmp_path / "gcs.key", os.urandom(32))
    stamp = tmp_path / "state" / "signing.ts"
    stamp.parent.mkdir()
    make_link(signing_key_file=path, signing_timestamp_file=str(stamp)).stop()
    assert read_signing_timestamp(str(stamp)) > signing_timestamp_now() - 10 * 100_000
    assert not (tmp_path / "gcs.key.timestamp").exists()


def test_the_timestamp_is_saved_periodically_and_catches_up_with_the_clock(make_link, tmp_path,
                                                                          monkeypatch):
    monkeypatch.setattr(px4_link, "_SIGNING_SAVE_PERIOD_S", 0.2)
    later = signing_timestamp_now() + 500 * 100_000
    path = write_key(tmp_path / "gcs.key", os.urandom(32))
    link = make_link(signing_key_file=path)
    stamp = str(tmp_path / "gcs.key.timestamp")
    start = read_signing_timestamp(stamp)
    assert start < later
    monkeypatch.setattr(px4_link, "signing_timestamp_now", lambda: later)  # the clock moves on
    assert wait_until(lambda: read_signing_timestamp(stamp) >= later, 2.0)
    assert link._conn.mav.signing.timestamp >= later  # the next frames carry it


def test_a_corrupt_or_unreadable_timestamp_file_stops_the_start_naming_it(make_link, tmp_path):
    path = write_key(tmp_path / "gcs.key", os.urandom(32))
    stamp = tmp_path / "gcs.key.timestamp"
    stamp.write_text("not a number\n")
    os.chmod(stamp, 0o600)
    link = make_link(start=False, signing_key_file=path)
    with pytest.raises(Px4LinkError, match=f"{stamp}.*holds"):
        link.start()
    assert not link.is_running
    stamp.unlink()
    stamp.mkdir()
    link = make_link(start=False, signing_key_file=path)
    with pytest.raises(Px4LinkError, match=f"{stamp}.*not a regular file"):
        link.start()

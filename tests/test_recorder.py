"""The run recorder: CAN log (python-can candump .log, rotation), dig CSV and digs.jsonl, restart."""

import errno
import json
import logging
import os
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from wlctl.control import recorder as rmod
from wlctl.control.recorder import Recorder
from wlctl.control.rundir import can_log_files, last_soil_estimate, read_digs
from wlctl.soil import record as dig_record
from wlctl.soil.params import SoilParams

SOIL_A = SoilParams(gamma=1850.0, C=518.0, C_a=53.8, phi=0.075, delta=0.609, k_c=1930.0, k_phi=190.0, n=0.94)
SOIL_B = SOIL_A.replace(C=700.0, phi=0.2)
T0 = 1_715_240_000.0


def make_record(n: int = 20) -> dig_record.DigRecord:
    t = np.linspace(0.0, 1.9, n)
    return dig_record.DigRecord(
        t=t, d=0.3 * t / t[-1], L_t=0.5 * t / t[-1] + 0.01, rho=np.full(n, 1.2) + 0.01 * t,
        alpha=np.full(n, 0.6), W_load=1000.0 * t, F_T=2e4 + 1234.5678 * t, F_N=1e4 - 3.3 * t,
    )


def frame(i: int, ts: float | None = None) -> can.Message:
    return can.Message(
        arbitration_id=0x0CF00400 + (i % 5), is_extended_id=True, dlc=8,
        data=bytes((i + k) & 0xFF for k in range(8)), timestamp=T0 + 0.002 * i if ts is None else ts, channel="can0",
    )


def read_all(directory) -> list[can.Message]:
    out = []
    for path in can_log_files(directory):
        with can.LogReader(path) as reader:
            out.extend(reader)
    return out


def test_virtual_bus_frames_received_and_sent_are_in_the_log(tmp_path):
    channel = f"rec-{uuid.uuid4().hex}"
    node = can.Bus(interface="virtual", channel=channel)
    ctrl = can.Bus(interface="virtual", channel=channel)
    try:
        with Recorder(tmp_path / "run", flush_interval_s=0.01) as rec:
            sent_by_node = [frame(i) for i in range(3)]
            received = []
            for m in sent_by_node:
                node.send(m)
                got = ctrl.recv(1.0)
                assert got is not None
                received.append(got)
                rec.on_frame(got)
            cmd = can.Message(arbitration_id=0x0CFE0027, is_extended_id=True, data=b"\x01\x02\x03\x04\x05\x06\x07\x08")
            before = time.time()
            ctrl.send(cmd)
            rec.on_frame(cmd, tx=True)
        assert not cmd.timestamp and cmd.is_rx  # the caller's message is not modified
    finally:
        node.shutdown()
        ctrl.shutdown()
    files = can_log_files(tmp_path / "run")
    assert [p.name for p in files] == ["can-000001.log"]  # closed: renamed, no can.log left
    logged = read_all(tmp_path / "run")
    assert len(logged) == 4
    for got, m in zip(logged[:3], received):
        assert got.arbitration_id == m.arbitration_id and got.is_extended_id
        assert bytes(got.data) == bytes(m.data)
        assert got.timestamp == pytest.approx(m.timestamp, abs=1e-6)
        assert got.is_rx and got.channel == "can0"  # the log's one interface name (the bus channel is 36 characters)
    tx = logged[3]
    assert tx.arbitration_id == 0x0CFE0027 and bytes(tx.data) == bytes(range(1, 9))
    assert not tx.is_rx and tx.channel == "can0"
    assert before - 1e-6 <= tx.timestamp <= time.time() + 1e-6  # stamped by the recorder


def test_as_a_listener_on_a_notifier_it_logs_every_received_frame_and_the_sent_ones_at_their_time(tmp_path):
    """The recorder attached to the bus side as a python-can Listener; sent frames through on_message_sent."""
    channel = f"rec-{uuid.uuid4().hex}"
    node = can.Bus(interface="virtual", channel=channel)
    ctrl = can.Bus(interface="virtual", channel=channel)
    rec = Recorder(tmp_path, background=False)
    reader = can.BufferedReader()  # after the recorder: a frame it hands out has reached the recorder first
    notifier = can.Notifier(ctrl, [rec, reader])
    try:
        assert isinstance(rec, can.Listener)
        for i in range(3):
            node.send(frame(i))
        received = [reader.get_message(5.0) for _ in range(3)]
        assert all(m is not None for m in received)
    finally:
        notifier.stop()
        node.shutdown()
        ctrl.shutdown()
    assert not rec.closed  # the notifier's stop() leaves closing to the recorder's owner
    sent_at = received[-1].timestamp + 0.5  # in the received frames' time base (the virtual bus: receive time)
    cmd = can.Message(arbitration_id=0x0CFE0027, is_extended_id=True, data=bytes(range(8)), timestamp=T0 - 5.0)
    rec.on_message_sent(cmd, timestamp=sent_at)
    rec.close()
    logged = read_all(tmp_path)
    assert [(m.arbitration_id, bytes(m.data), m.is_rx) for m in logged] == [
        *((m.arbitration_id, bytes(m.data), True) for m in received), (0x0CFE0027, bytes(range(8)), False)]
    assert [m.timestamp for m in logged] == pytest.approx([*(m.timestamp for m in received), sent_at], abs=1e-6)
    assert cmd.is_rx and cmd.timestamp == T0 - 5.0  # the caller's message is not modified


def test_constructed_messages_round_trip_with_timestamps(tmp_path):
    rec = Recorder(tmp_path, background=False)
    msgs = [frame(i) for i in range(50)]
    for m in msgs:
        rec.on_frame(m)
    assert rec.frames_written == 0  # only queued
    assert rec.flush_frames() == 50
    with can.LogReader(rec.can_log_path) as reader:
        assert len(list(reader)) == 50
    rec.close()
    logged = read_all(tmp_path)
    assert [(m.arbitration_id, bytes(m.data)) for m in logged] == [(m.arbitration_id, bytes(m.data)) for m in msgs]
    assert np.allclose([m.timestamp for m in logged], [m.timestamp for m in msgs], atol=1e-6, rtol=0)


def test_rotation_at_size_limit_loses_no_frame(tmp_path):
    limit = 2000
    n = 400
    with Recorder(tmp_path, max_log_bytes=limit, background=False) as rec:
        for i in range(n):
            rec.on_frame(frame(i))
            if i % 37 == 0:
                rec.flush_frames()
    files = can_log_files(tmp_path)
    assert len(files) >= 5 and rec.rotations == len(files)
    assert [p.name for p in files] == [f"can-{k:06d}.log" for k in range(1, len(files) + 1)]
    line = max(len(s) for s in files[0].read_text().splitlines(keepends=True))
    for p in files[:-1]:
        assert limit <= p.stat().st_size < limit + line  # rotated when the size limit was reached
    assert files[-1].stat().st_size < limit + line
    logged = read_all(tmp_path)
    assert len(logged) == n and rec.frames_written == n and rec.frames_dropped == 0
    assert [bytes(m.data) for m in logged] == [bytes(frame(i).data) for i in range(n)]
    assert [m.timestamp for m in logged] == pytest.approx([frame(i).timestamp for i in range(n)], abs=1e-6)


def test_restart_keeps_a_crashed_runs_can_log(tmp_path):
    (tmp_path / "can").mkdir()
    crashed = "(1715240000.000000) can0 0CF00400#0001020304050607 R\n"
    (tmp_path / "can" / "can-000001.log").write_text(crashed)
    (tmp_path / "can" / "can.log").write_text(crashed)  # left behind by a crash
    with Recorder(tmp_path, background=False) as rec:
        assert (tmp_path / "can" / "can-000002.log").read_text() == crashed
        rec.on_frame(frame(7))
    assert [p.name for p in can_log_files(tmp_path)] == ["can-000001.log", "can-000002.log", "can-000003.log"]
    assert len(read_all(tmp_path)) == 3


def test_background_thread_writes_frames_before_close(tmp_path):
    rec = Recorder(tmp_path, flush_interval_s=0.01)
    try:
        for i in range(20):
            rec.on_frame(frame(i))
        deadline = time.monotonic() + 3.0
        while rec.frames_written < 20 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert rec.frames_written == 20
        with can.LogReader(rec.can_log_path) as reader:
            assert len(list(reader)) == 20  # in the file (OS), not only in memory
    finally:
        rec.close()


def test_a_burst_of_frames_is_queued_and_all_written(tmp_path):
    """5000 frames at once (on_frame only queues; its cost, about 0.5 µs a frame, is a benchmark's business, not a
    timed assertion here): none dropped, all written by the recorder's thread."""
    with Recorder(tmp_path, max_pending_frames=100_000) as rec:
        for i in range(5000):
            rec.on_frame(frame(i))
    assert rec.frames_written == 5000 and rec.frames_dropped == 0


def test_dig_csv_round_trips_through_record_read(tmp_path):
    rec_in = make_record()
    with Recorder(tmp_path, background=False) as rec:
        line = rec.write_dig(1, rec_in, {"theta": SOIL_A})
    assert line["csv"] == "digs/dig-0001.csv"
    path = tmp_path / line["csv"]
    text = path.read_text()
    assert text.startswith("# wlctl dig record: dig 1, 20 samples\n")
    assert "\n# units: t s, d m, L_t m, rho rad, alpha rad, W_load N, F_T N, F_N N\nt,d,L_t,rho,alpha,W_load,F_T,F_N\n" in text
    back = dig_record.read(path)
    for name in dig_record.COLUMNS:
        np.testing.assert_array_equal(getattr(back, name), getattr(rec_in, name))
    assert not list((tmp_path / "digs").glob(".*.tmp"))


def test_digs_jsonl_lines_parse_and_follow_the_json_rule(tmp_path):
    result = {
        "theta": SOIL_A,
        "nrmse_F_T": np.float64(0.031),
        "nrmse_F_N": float("nan"),
        "energy_J": 1.5e5,
        "payload_kg": np.float32(2500.0),
        "energy_per_kg": float("inf"),
        "timings": {"identify_s": 1.2, "plan_s": np.array([0.5, -np.inf])},
        "n_samples": np.int64(20),
        "ok": np.bool_(True),
        "note": object(),
        "index": 99,  # overridden by the recorder
    }
    with Recorder(tmp_path, background=False, clock=lambda: T0) as rec:
        rec.write_dig(1, make_record(), result)
        rec.write_dig(2, make_record(), {"theta": SOIL_B})
    lines = (tmp_path / "digs.jsonl").read_text().splitlines()
    assert len(lines) == 2

    def no_constants(name):
        raise AssertionError(f"non-strict JSON constant {name}")

    first, second = (json.loads(s, parse_constant=no_constants) for s in lines)
    assert first["index"] == 1 and first["timestamp"] == T0 and first["csv"] == "digs/dig-0001.csv"
    assert first["theta"] == SOIL_A.as_dict()
    assert first["nrmse_F_T"] == 0.031 and first["payload_kg"] == 2500.0 and first["energy_J"] == 1.5e5
    assert first["nrmse_F_N"] is None and first["energy_per_kg"] is None
    assert first["timings"] == {"identify_s": 1.2, "plan_s": [0.5, None]}
    assert first["n_samples"] == 20 and first["ok"] is True
    assert first["note"].startswith("<object object")
    assert first["converted"] == {
        "nrmse_F_N": "nan", "energy_per_kg": "inf", "timings.plan_s[1]": "-inf", "note": "repr",
    }
    assert second["theta"] == SOIL_B.as_dict() and "converted" not in second
    assert last_soil_estimate(tmp_path) == SOIL_B


def test_fsync_is_called_for_every_file(tmp_path, monkeypatch):
    synced: list[str] = []
    real_fsync = os.fsync

    def counting_fsync(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", counting_fsync)
    run = tmp_path / "run"
    rec = Recorder(run, background=False)
    rec.on_frame(frame(0))
    synced.clear()
    rec.write_dig(1, make_record(), {"theta": SOIL_A})
    assert synced.count(str(run / "digs.jsonl")) == 1
    assert str(run) in synced  # digs.jsonl was created: the directory entry is synced too
    assert str(run / "digs") in synced and str(run / "digs" / ".dig-0001.csv.tmp") in synced
    assert str(run / "can" / "can.log") in synced  # the dig's CAN traffic is on disk before its line
    synced.clear()
    rec.write_dig(2, make_record(), {"theta": SOIL_B})
    assert synced.count(str(run / "digs.jsonl")) == 1 and str(run) not in synced  # appended, not created
    rec.close()
    assert str(run / "can") in synced  # the rename of the closed log


def test_torn_last_line_is_skipped_and_the_previous_theta_returned(tmp_path, caplog):
    with Recorder(tmp_path, background=False) as rec:
        rec.write_dig(1, make_record(), {"theta": SOIL_A})
        rec.write_dig(2, make_record(), {"theta": SOIL_B})
    torn = json.dumps({"index": 3, "theta": SOIL_A.replace(C=1.0).as_dict()})[:40]
    with open(tmp_path / "digs.jsonl", "ab") as fh:
        fh.write(torn.encode())  # a crash in the middle of the append
    with caplog.at_level(logging.WARNING, logger="wlctl.control.rundir"):
        assert last_soil_estimate(tmp_path) == SOIL_B
    assert read_digs(tmp_path).skipped == [(3, "torn last line")]
    assert "skipped 1 unreadable line" in caplog.text

    # The next run terminates the torn line before appending: its own line stays readable.
    with Recorder(tmp_path, background=False) as rec:
        assert rec.next_index == 3
        rec.write_dig(rec.next_index, make_record(), {"theta": SOIL_A})
    digs = read_digs(tmp_path)
    assert [e["index"] for e in digs.entries] == [1, 2, 3]
    assert [n for n, _ in digs.skipped] == [3] and digs.skipped[0][1].startswith("not JSON")
    assert last_soil_estimate(tmp_path) == SOIL_A


def test_no_file_or_no_theta_gives_none(tmp_path):
    assert last_soil_estimate(tmp_path) is None
    assert last_soil_estimate(tmp_path / "missing") is None
    with Recorder(tmp_path, background=False) as rec:
        rec.write_dig(1, make_record(), {"theta": None, "error": "identification did not converge"})
        assert last_soil_estimate(tmp_path) is None
        rec.write_dig(2, make_record(), {"theta": SOIL_A})
        rec.write_dig(3, make_record(), {"theta": {"gamma": 1800.0}})  # incomplete: passed over
    assert last_soil_estimate(tmp_path) == SOIL_A


def test_an_existing_dig_csv_is_never_overwritten(tmp_path):
    with Recorder(tmp_path, background=False) as rec:
        rec.write_dig(1, make_record(), {"theta": SOIL_A})
    with Recorder(tmp_path, background=False) as rec:
        assert rec.next_index == 2
        line = rec.write_dig(1, make_record(), {"theta": SOIL_B})
    assert line["csv"] == "digs/dig-0001-2.csv"
    assert sorted(p.name for p in (tmp_path / "digs").iterdir()) == ["dig-0001-2.csv", "dig-0001.csv"]


def test_write_errors_are_counted_and_never_raise(tmp_path, monkeypatch):
    rec = Recorder(tmp_path, background=False, retry_s=0.0)
    # digs.jsonl on a full disk
    os.symlink("/dev/full", tmp_path / "digs.jsonl")
    assert rec.write_dig(1, make_record(), {"theta": SOIL_A}) is None
    assert rec.write_errors == 1 and "digs.jsonl" in rec.last_error and rec.digs_written == 0
    os.unlink(tmp_path / "digs.jsonl")

    # the dig CSV cannot be written: the result line is still appended, with "csv": null
    def no_space(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(rmod.dig_record, "write", no_space)
    line = rec.write_dig(2, make_record(), {"theta": SOIL_A})
    assert line is not None and line["csv"] is None and rec.write_errors == 2
    assert last_soil_estimate(tmp_path) == SOIL_A
    monkeypatch.undo()

    # a failing fsync (I/O error) is counted the same way
    def eio(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(os, "fsync", eio)
    errors = rec.write_errors
    assert rec.write_dig(3, make_record(), {"theta": SOIL_B}) is None
    assert rec.write_errors > errors
    monkeypatch.undo()

    # the CAN log's disk fills up: that batch is dropped, the log reopened, earlier frames kept
    for i in range(3):
        rec.on_frame(frame(i))
    rec.flush_frames()
    logger = rec._can_log._logger
    healthy, logger.writer.file = logger.writer.file, open("/dev/full", "w")
    healthy.close()
    errors = rec.write_errors
    for i in range(3, 6):
        rec.on_frame(frame(i))
    assert rec.flush_frames() == 0
    assert rec.write_errors == errors + 1 and rec.frames_dropped == 3
    for i in range(6, 9):
        rec.on_frame(frame(i))
    assert rec.flush_frames() == 3  # reopened (retry_s=0): the broken file was renamed first
    rec.close()
    assert [bytes(m.data) for m in read_all(tmp_path)] == [bytes(frame(i).data) for i in (0, 1, 2, 6, 7, 8)]


def test_close_is_idempotent_and_frames_after_close_are_counted(tmp_path):
    rec = Recorder(tmp_path)
    rec.on_frame(frame(0))
    rec.submit_dig(1, make_record(), {"theta": SOIL_A})
    rec.close()
    rec.close()
    assert rec.closed and rec.frames_written == 1 and rec.digs_written == 1
    rec.on_frame(frame(1))  # never raises
    assert rec.frames_dropped == 1 and rec.write_errors == 0
    assert last_soil_estimate(tmp_path) == SOIL_A
    assert [p.name for p in can_log_files(tmp_path)] == ["can-000001.log"]


def test_submit_dig_returns_at_once_and_the_thread_writes_it(tmp_path):
    with Recorder(tmp_path, flush_interval_s=0.01) as rec:
        rec.submit_dig(1, make_record(), {"theta": SOIL_A})
        deadline = time.monotonic() + 3.0
        while rec.digs_written < 1 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert rec.digs_written == 1 and rec.stats["digs_pending"] == 0
    assert Path(tmp_path / "digs" / "dig-0001.csv").is_file()


def test_the_log_names_one_valid_linux_interface_for_every_frame(tmp_path):
    """can-utils' canplayer needs interface names Linux accepts (at most 15 characters, no '/', ':' or space): a bus
    channel that is one names the log's frames, received and sent alike; one that is not (a virtual bus's
    ``demo-<uuid>``) gives can0.  By hand from Linux's dev_valid_name (net/core/dev.c) and IFNAMSIZ = 16."""
    from wlctl.control.canlog import log_interface

    assert log_interface("vcan0") == "vcan0" and log_interface("can-loader-015") == "can-loader-015"  # 14 characters
    assert log_interface("239.74.163.2") == "239.74.163.2"  # udp_multicast's group: dots are allowed
    for bad in ("", ".", "..", "a/b", "can:0", "can 0", "x" * 16, f"demo-{uuid.uuid4()}"):
        assert log_interface(bad) == "can0", bad
    with Recorder(tmp_path / "a", channel="vcan0", background=False) as rec:
        rec.on_frame(can.Message(arbitration_id=0x0CFF1080, data=bytes(8), channel="something-else", timestamp=T0))
        rec.on_frame(can.Message(arbitration_id=0x0CFE0027, data=bytes(8)), tx=True)
    lines = "".join(p.read_text() for p in can_log_files(tmp_path / "a")).splitlines()
    assert [line.split()[1] for line in lines] == ["vcan0", "vcan0"]


def test_the_sample_logs_name_valid_linux_interfaces():
    """tests/data's candump sample log plays with canplayer: every line's interface is at most 15 characters."""
    path = Path(__file__).parent / "data" / "sand-1dig.log"
    names = {line.split()[1] for line in path.read_text().splitlines()}
    assert names == {"can0"}

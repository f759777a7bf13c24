"""`legnet master --imu URL` on the bench: the emulated body unit's IMU (`legnet slaves --imu-serve`) on loopback
sockets, a hand-made stream with damage in it, a link that never comes up, and options refused in one line.

Real-time tests (the bench roles are separate processes): behaviour is checked on link time stamps and against the
same world run on the virtual clock; the bounds are generous."""
import json
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from legnet.records.recording import iter_messages
from processes import free_port, stop, wait_listening
from protocol import imuframe as f

LEGNET = [sys.executable, "-m", "legnet"]


def _body(path):
    return {m["cycle"]: m for _, m in iter_messages(path, topics={"/legnet/estimate/body"})}


def _column(msgs, key, cycles):
    return np.array([np.nan if msgs[c][key] is None else msgs[c][key] for c in cycles], dtype=float)


def test_master_with_the_emulated_imu_gives_the_fused_state_of_legnet_run(tmp_path):
    cfg = tmp_path / "mujoco.toml"
    # a body clock 200 ppm off link time: large beside what a loaded host's scatter does to the fitted rate
    cfg.write_text('[robot]\nmodel = "mujoco"\n[imu]\nclock_ppm = 200.0\n')
    link_port, imu_port = free_port(), free_port()
    board = subprocess.Popen(LEGNET + ["slaves", "--link", f"tcp-listen://127.0.0.1:{link_port}", "--imu-serve",
                                       f"tcp-listen://127.0.0.1:{imu_port}", "--config", str(cfg), "--duration", "0",
                                       "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_listening(board, link_port)
        wait_listening(board, imu_port)
        rec = tmp_path / "master.mcap"
        out = subprocess.run(LEGNET + ["master", "--link", f"tcp://127.0.0.1:{link_port}", "--imu",
                                       f"tcp://127.0.0.1:{imu_port}", "--config", str(cfg), "--duration", "4", "--json",
                                       "--quiet", "--record", str(rec)], capture_output=True, text=True, timeout=120)
    finally:
        board_out, board_err = stop(board)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    truth = json.loads(board_out)["imu"]["truth"]
    imu = s["imu"]
    assert imu["samples"] > 2000 and imu["bad_crc"] == 0 and imu["garbage_bytes"] == 0, imu
    # the body unit's clock runs [imu] clock_ppm off link time: the aligner sees it (a sign error would be -200)
    assert 150.0 < imu["alignment"]["rate_ppm"] < 250.0, imu["alignment"]
    # every recorded sample's link time against the board's truth for its body-clock stamp: late by the stream's
    # least delay (never early by more than the envelope's scatter), and not by whole milliseconds
    errs = []
    for _, m in iter_messages(str(rec), topics={"/legnet/imu"}):
        for t, c in zip(m["t_ns"], m.get("t_body_us", [])):
            dc = (c - truth["body_us_first"]) & 0xFFFFFFFF
            errs.append((t - (truth["link_ns_first"] + dc * 1e3 * (1 + truth["rate_ppm"] * 1e-6))) / 1e3)
    errs = np.array(errs)
    assert errs.size > 2000
    assert -50.0 < np.median(errs) < 3000.0, np.percentile(errs, [1, 50, 99])
    # the recording replays to the live run's fused estimates, bit for bit (the recorded samples and info)
    r = subprocess.run(LEGNET + ["replay", str(rec), "--fast", "--json", "--quiet"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["body"]["digest"] == s["body"]["digest"]
    # the same world on the virtual clock (`legnet run`): the fused estimates agree cycle by cycle
    vrec = tmp_path / "virtual.mcap"
    v = subprocess.run(LEGNET + ["run", "--config", str(cfg), "--clock", "virtual", "--duration", "4", "--json",
                                 "--quiet", "--record", str(vrec)], capture_output=True, text=True, timeout=300)
    assert v.returncode == 0, v.stderr
    a, b = _body(str(rec)), _body(str(vrec))
    cycles = sorted(c for c in set(a) & set(b) if a[c]["valid"] and b[c]["valid"])
    assert len(cycles) > 0.6 * 4 * 300, (len(cycles), s["body"])
    for key, bound in (("roll_deg", 0.5), ("pitch_deg", 0.5), ("height_mm", 5.0)):
        d = _column(a, key, cycles) - _column(b, key, cycles)
        rms = float(np.sqrt(np.nanmean(d ** 2)))
        assert rms < bound, (key, rms)


def _master_against_a_board(link_port, imu_url, duration, stopping=()):
    """`legnet master --imu IMU_URL` for DURATION s against `legnet slaves` (no IMU of its own) listening on LINK_PORT:
    the master's completed process. The body unit threads' events in STOPPING are set once the master has ended, and
    then the board is stopped."""
    board = subprocess.Popen(LEGNET + ["slaves", "--link", f"tcp-listen://127.0.0.1:{link_port}", "--duration", "0",
                                       "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_listening(board, link_port)
        return subprocess.run(LEGNET + ["master", "--link", f"tcp://127.0.0.1:{link_port}", "--imu", imu_url,
                                        "--duration", duration, "--json", "--quiet"],
                              capture_output=True, text=True, timeout=120)
    finally:
        for evt in stopping:
            evt.set()
        stop(board)


def _serve_damaged_stream(port, stop_evt, sent):
    """A body unit on a socket whose line is damaged: garbage, cut frames and bit errors among good frames."""
    srv = socket.create_server(("127.0.0.1", port))
    srv.settimeout(30)
    conn, _ = srv.accept()
    info = f.encode_info(f.ImuInfoFrame(16, 1000.0, 2000.0, 24.0, (0.0, 0.0, 0.0), 1e-4))
    k = 0
    t0 = time.monotonic()
    try:
        while not stop_evt.is_set():
            out = bytearray(info if k % 1000 == 0 else b"")
            while k < (time.monotonic() - t0) * 1000:
                raw = bytearray(f.encode_sample(f.ImuSampleFrame(k & 0xFFFF, 1000 * k, (0, 0, 0), (0, 0, 1365))))
                if k % 97 == 5:
                    out += b"\x13\x37garbage\xb0"
                if k % 89 == 3:
                    raw[10] ^= 0x08  # a bit error: a bad CRC
                    sent["bad"] += 1
                if k % 83 == 7:
                    raw = raw[:11]  # cut short
                    sent["bad"] += 1
                out += raw
                k += 1
            sent["frames"] = k
            conn.sendall(bytes(out))
            time.sleep(0.002)
    except OSError:
        pass
    finally:
        conn.close()
        srv.close()


def test_damage_on_the_imu_link_is_counted_and_skipped(tmp_path):
    link_port, imu_port = free_port(), free_port()
    sent = {"frames": 0, "bad": 0}
    done = threading.Event()
    body_unit = threading.Thread(target=_serve_damaged_stream, args=(imu_port, done, sent), daemon=True)
    body_unit.start()
    out = _master_against_a_board(link_port, f"tcp://127.0.0.1:{imu_port}", "3", stopping=(done,))
    assert out.returncode == 0, out.stderr
    imu = json.loads(out.stdout)["imu"]
    assert imu["bad_crc"] + imu["bad_length"] > 10 and imu["garbage_bytes"] > 100, imu
    assert imu["samples"] > 1500 and imu["lost"] > 10, imu  # the damaged frames are lost samples, the rest all came
    assert json.loads(out.stdout)["body"]["estimates"] > 0


def _write_to_pty(path, stop_evt, sent):
    """A body unit on the far side of the master's pty: info, then 1 kHz samples, until stopped."""
    import os

    deadline = time.monotonic() + 60
    while not os.path.exists(path) and time.monotonic() < deadline:
        time.sleep(0.02)
    fd = os.open(path, os.O_WRONLY | os.O_NOCTTY)
    try:
        os.write(fd, f.encode_info(f.ImuInfoFrame(16, 1000.0, 2000.0, 24.0, None, 0.0175)))
        t0, k = time.monotonic(), 0
        while not stop_evt.is_set():
            out = b""
            while k < (time.monotonic() - t0) * 1000:
                out += f.encode_sample(f.ImuSampleFrame(k & 0xFFFF, (7_000_000 + 1000 * k) & 0xFFFFFFFF, (3, -1, 0),
                                                        (0, 0, 1365)))
                k += 1
            if out:
                os.write(fd, out)
            sent["frames"] = k
            time.sleep(0.002)
    except OSError:
        pass
    finally:
        os.close(fd)


def test_master_reads_the_imu_stream_on_its_own_pty(tmp_path):
    link_port = free_port()
    path = str(tmp_path / "imu.pty")
    sent = {"frames": 0}
    done = threading.Event()
    body_unit = threading.Thread(target=_write_to_pty, args=(path, done, sent), daemon=True)
    body_unit.start()
    try:
        out = _master_against_a_board(link_port, f"pty://?link={path}", "3", stopping=(done,))
    finally:
        body_unit.join(10)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    imu = s["imu"]
    assert imu["samples"] > 1000 and imu["bad_crc"] == 0 and imu["lost"] == 0, imu
    assert imu["info"]["gyro_bias_rps"] is None  # the body unit measured no standstill: NaN on the wire
    assert s["body"]["estimates"] > 0


def test_an_imu_link_that_never_comes_up_fails_in_one_line():
    link_port, imu_port = free_port(), free_port()
    out = _master_against_a_board(link_port, f"tcp://127.0.0.1:{imu_port}", "1.5")
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith(f"legnet: --imu tcp://127.0.0.1:{imu_port} never came up during the run"), out.stderr


def test_imu_options_that_cannot_work_are_refused_in_one_line(tmp_path):
    bits24 = tmp_path / "bits24.toml"
    bits24.write_text('[robot]\nmodel = "mujoco"\n[imu]\nbits = 24\n')
    for args, why in (
        (["master", "--link", "tcp://127.0.0.1:1", "--imu", "udp://127.0.0.1:2"], "byte stream"),
        (["master", "--link", "tcp://127.0.0.1:1", "--imu", "serial:///dev/null?baud=9600"], "cannot carry"),
        (["master", "--link", "virtual://", "--imu", "tcp://127.0.0.1:2"], "--imu is for a real link"),
        (["slaves", "--link", "tcp-listen://127.0.0.1:1", "--imu-serve", "tcp-listen://127.0.0.1:2"], "MuJoCo world"),
        (["slaves", "--link", "tcp-listen://127.0.0.1:1", "--imu-serve", "tcp-listen://127.0.0.1:2", "--config",
          str(bits24)], "16-bit counts"),
    ):
        out = subprocess.run(LEGNET + args + ["--duration", "1"], capture_output=True, text=True, timeout=60)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1 and lines[0].startswith("legnet: ") and why in lines[0], (
            args, out.stderr)


def test_an_imu_listener_on_a_taken_port_is_refused_in_one_line(tmp_path):
    cfg = tmp_path / "mujoco.toml"
    cfg.write_text('[robot]\nmodel = "mujoco"\n')
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        for args, what in ((["master", "--link", f"tcp://127.0.0.1:{free_port()}", "--imu"], "--imu"),
                           (["slaves", "--link", f"tcp-listen://127.0.0.1:{free_port()}", "--config", str(cfg),
                             "--imu-serve"], "--imu-serve")):
            out = subprocess.run(LEGNET + args + [f"tcp-listen://127.0.0.1:{port}", "--duration", "1"],
                                 capture_output=True, text=True, timeout=120)
            lines = out.stderr.strip().splitlines()
            assert out.returncode == 2 and len(lines) == 1, out.stderr
            assert lines[0].startswith(f"legnet: {what} tcp-listen://127.0.0.1:{port}: cannot listen there"), lines

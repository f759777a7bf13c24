"""`legnet monitor`: the textual UI tested headless with its pilot, on a recording."""
from collections import Counter

import pytest

pytest.importorskip("textual")

from legnet.cli.monitor import build_app  # noqa: E402
from legnet.records.monitor import MonitorState, recording_messages, recording_timeline  # noqa: E402
from legnet.records.recording import read_recording  # noqa: E402


@pytest.fixture(scope="module")
def recording(recorded_run):
    return read_recording(recorded_run[0])


async def test_monitor_shows_link_quality_timing_pose_and_management(recording):
    rec = recording
    timeline = recording_timeline(rec)
    t_last = timeline[-1][0]
    timeline.append((t_last + 1, "/legnet/mgmt", {"t_ns": t_last + 1, "address": 2, "op": "read", "register": 5,
                                                  "value": 0, "result": "failed", "status": None, "response_value": None,
                                                  "error": "no answer"}))
    app = build_app(lambda: recording_messages(timeline, None), "run.mcap", 6, 863.3)
    async with app.run_test(size=(110, 48)) as pilot:
        for _ in range(200):
            if app.finished:
                break
            await pilot.pause(0.05)
        assert app.finished and app.error is None
        board = app.query_one("#board")
        board.refresh_view()
        await pilot.pause()
        table = app.query_one("#slaves")
        window = rec.cycles[-300:]
        for slot in (0, 3):
            c = Counter(m["status"][slot] for m in window)
            assert table.get_cell(str(slot), "ok") == f"{100.0 * c['ok'] / len(window):.1f}"
            assert table.get_cell(str(slot), "corrupt") == str(c.get("corrupt", 0))
        last_legs = rec.channels["/legnet/estimate/legs"][-1]
        assert table.get_cell("1", "leg") in (last_legs["state"][1], "-")
        assert "management ok 0, failed 1" in str(app.query_one("#mgmt").render())
        assert "read 2:5 failed" in str(app.query_one("#mgmt").render())
        valid = [m for m in rec.channels["/legnet/estimate/pose"] if m["valid"]][-1]
        assert f"height {valid['height_mm']:.1f} mm" in str(app.query_one("#pose").render())
        spark = app.query_one("#spark0")
        assert list(spark.data) == [m["strain_ue"][0] or 0.0 for m in rec.channels["/legnet/estimate/legs"][-90:]]
        lat = max(m["lateness_ns"] for m in window) / 1e3
        assert app.state.timing()["max_us"] == lat
        await pilot.press("p")
        assert board.paused
        await pilot.press("q")
    assert not app.is_running


def test_state_windows_are_bounded():
    s = MonitorState(6, slack_us=800.0)
    for k in range(5000):
        s.feed("/legnet/cycles", {"cycle": k, "sample_time_ns": k, "lateness_ns": 1000 * (k % 7),
                                  "status": ["ok"] * 5 + ["missing" if k % 2 else "ok"], "value": [1] * 6})
    assert len(s.status_window) == 300 and len(s.strain[0]) == 90 and len(s.lateness_us) == 300
    q = s.slot_quality()
    assert q[0]["ok_pct"] == 100.0 and q[5]["ok_pct"] == 50.0 and q[5]["missing"] == 150
    assert s.timing()["max_us"] == 6.0 and s.timing()["max_pct_of_slack"] == 100.0 * 6.0 / 800.0


async def test_a_stream_that_never_came_up_ends_the_ui_with_its_error():
    """Before: a monitor on ws://HOST:PORT with no server there opened its UI on a notification of the traceback's
    last line and stayed open, showing nothing; now the UI ends and cmd_monitor says it in one line (exit 2)."""
    async def refused():
        raise ConnectionRefusedError(111, "Connect call failed ('127.0.0.1', 1)")
        yield  # an async generator, as foxglove_messages is

    app = build_app(refused, "ws://127.0.0.1:1")
    async with app.run_test(size=(110, 48)) as pilot:
        for _ in range(200):
            if app.finished:
                break
            await pilot.pause(0.05)
    assert app.never_up and not app.is_running and "ConnectionRefusedError" in app.error


def test_a_target_that_is_neither_a_stream_nor_a_recording(capsys):
    from legnet.cli import main

    assert main(["monitor", "bogus://x"]) == 2
    err = capsys.readouterr().err
    assert err == "legnet: bogus://x: a monitor reads ws://HOST:PORT (a --foxglove server) or a recording FILE.mcap\n"

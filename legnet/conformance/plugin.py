"""pytest plugin: ``pytest --legnet-target URL`` runs the conformance tests against the slave implementation at URL.

Registered through the ``pytest11`` entry point ``legnet``. Fixtures: ``legnet_target`` (a TargetDriver, one per test
session), ``clause`` (record the clause a test checks and its measured margin). Results per clause go to the terminal
summary and, with ``--legnet-results FILE``, to a JSON file that ``legnet conformance`` turns into its table.

Verdicts: pass, marginal, fail (the target broke the clause), skip, and error: the target went away (its link went down,
or it fell silent for the target timeout) during that test, or before it, so the test could not run. The results of the
tests that ran before are kept as they were.
"""
from __future__ import annotations

import json
import sys

import pytest

from legnet.conformance import TESTER_OPTIONS

_RESULTS: list[dict] = []
# how far behind the wall clock the tester may fall with an in-process board and still stamp its syncs on the grid:
# 15 cycles, well inside the 64 cycles the driver keeps to file late replies in (and the 30 a management answer waits)
IN_PROCESS_BOARD_GRID_LAG_S = 0.05
_GONE_DURING: list[str] = []  # the test during which the target went away (at most one: every cycle after it fails)


def pytest_addoption(parser):
    group = parser.getgroup("legnet")
    group.addoption("--legnet-target", metavar="URL", default=None,
                    help="slave implementation to test: virtual://, serial://PATH, tcp://HOST:PORT, can://virtual/bench, ...")
    group.addoption("--legnet-results", metavar="FILE", default=None, help="write per-clause results as JSON")
    for _, flag, how in TESTER_OPTIONS:  # `legnet conformance` offers the same settings (legnet/cli/hil.py)
        group.addoption(flag, **how)
    group.addoption("--legnet-progress", metavar="FILE", default=None,
                    help="append each clause's result to FILE as one JSON line the moment its test finishes")
    group.addoption("--legnet-master", metavar="URL", default=None,
                    help="master implementation to test: the suite serves emulated (partly faulty) slaves on URL")
    group.addoption("--legnet-master-seconds", type=float, default=5.0, help="how long to observe the master")
    group.addoption("--legnet-board", metavar="URL", default=None,
                    help="also run an emulated slave board on URL in this process (in-process buses: can://virtual/...)")
    group.addoption("--legnet-board-fault", metavar="FAULT", action="append", default=[],
                    help="a --fault for that board (late-reply-us=N, drop=P, corrupt=P, ignore-commands, stuck-sample)")


@pytest.hookimpl(tryfirst=True)  # before pytest-xdist's hook turns -n into workers
def pytest_cmdline_main(config):
    """The conformance suite runs its clauses in order in one process (one target, one session-wide driver): a -n for
    pytest-xdist (a project's addopts, PYTEST_ADDOPTS) is turned off when a target or a master is given."""
    if (config.getoption("--legnet-target") or config.getoption("--legnet-master")) \
            and getattr(config.option, "numprocesses", None):
        config.option.numprocesses = 0
        config.option.dist = "no"


def pytest_configure(config):
    config.addinivalue_line("markers", "legnet_clause(clause): the SPEC.md clause a conformance test checks")


@pytest.fixture(scope="session")
def legnet_target(request):
    url = request.config.getoption("--legnet-target")
    if url is None:
        pytest.skip("no --legnet-target given")
    from .driver import TargetDriver, TargetError

    board = None
    board_url = request.config.getoption("--legnet-board")
    if board_url:
        board = _BoardThread(board_url, request.config.getoption("--legnet-board-fault"))
        board.start()
    try:
        try:
            # the board in this process shares the tester's time line and CPU: a stall of this host delays both, so
            # the tester stamps its syncs on the grid while it catches up (driver.py, grid_lag_s)
            lag = IN_PROCESS_BOARD_GRID_LAG_S if board is not None and board_url == url else 0.0
            from protocol.params import ProtocolParams

            params = ProtocolParams(network_id=request.config.getoption("--legnet-network-id"))
            driver = TargetDriver(url, params, timeout_s=request.config.getoption("--legnet-target-timeout"),
                                  grid_lag_s=lag, clock_offset_ppm=request.config.getoption("--legnet-clock-offset-ppm"))
        except TargetError as exc:  # nothing to test: one line, not one traceback per test
            path = request.config.getoption("--legnet-results")
            if path:
                with open(path, "w") as f:
                    json.dump({"target_error": str(exc)}, f)
            pytest.exit(str(exc), returncode=3)
        yield driver
        driver.close()
    finally:
        if board is not None:
            board.stop()


@pytest.fixture(autouse=True)
def _legnet_target_still_there(request):
    """A test after the target went away is not run: it errors at once with why (never waits on a dead link)."""
    if "legnet_target" not in request.fixturenames:
        return
    driver = request.getfixturevalue("legnet_target")
    if driver.gone is not None:
        from .driver import TargetGone

        during = f" during {_GONE_DURING[0]}" if _GONE_DURING else ""
        raise TargetGone(f"not run: target gone{during} ({driver.gone})")


@pytest.fixture(scope="session")
def legnet_master_capture(request):
    url = request.config.getoption("--legnet-master")
    if url is None:
        pytest.skip("no --legnet-master given")
    from .master_capture import capture_master

    return capture_master(url, request.config.getoption("--legnet-master-seconds"))


class _BoardThread:
    """`legnet slaves` in a thread of this process (python-can's virtual bus only reaches within one process)."""

    def __init__(self, url: str, faults: list[str]):
        import threading

        self.url, self.faults = url, faults
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="legnet-board", daemon=True)

    def _run(self):
        from legnet.config import Config
        from legnet.roles.common import parse_faults
        from legnet.roles.slave_board import run_slaves

        run_slaves(Config(), self.url, list(range(6)), parse_faults(self.faults), None, stop_flag=self._stop.is_set)

    def start(self):
        # two real-time loops in one process (the suite's tester and this board) take turns at the GIL: a thread that
        # does not block keeps it for the switch interval (5 ms by default, more than a 3.3 ms cycle), so the other
        # misses its deadline whenever the host is busy; 0.5 ms bounds that wait
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch, 0.0005))
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=10)
        sys.setswitchinterval(self._switch)


class ClauseRecorder:
    def __init__(self, node):
        self.node = node
        self.entries: list[dict] = []

    def __call__(self, clause: str, *, margin_us: float | None = None, marginal: bool = False, detail: str = ""):
        self.entries.append({"clause": clause, "margin_us": margin_us, "marginal": marginal, "detail": detail})


@pytest.fixture
def clause(request):
    rec = ClauseRecorder(request.node)
    request.node._legnet_clause = rec
    return rec


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    rec = getattr(item, "_legnet_clause", None)
    marker = item.get_closest_marker("legnet_clause")
    if report.when != "call" and not (report.when == "setup" and report.failed):
        return
    if rec is None and marker is None:
        return
    gone = _target_gone(item, call)
    entries = (rec.entries if rec is not None else []) or [
        {"clause": marker.args[0] if marker else item.name, "margin_us": None, "marginal": False, "detail": ""}]
    for e in entries:
        verdict = "fail" if report.failed else ("marginal" if e["marginal"] else ("pass" if report.passed else "skip"))
        message = _failure_message(report) if report.failed else ""
        if gone is not None:  # not the clause's verdict: the target was not there to be tested
            verdict, message = "error", gone
        _RESULTS.append({"test": item.name, "clause": e["clause"], "verdict": verdict, "margin_us": e["margin_us"],
                         "detail": " | ".join(x for x in (message, e["detail"]) if x)})
        progress = item.config.getoption("--legnet-progress")
        if progress:  # `legnet conformance` prints each clause as it finishes
            with open(progress, "a") as f:
                f.write(json.dumps(_RESULTS[-1]) + "\n")


def _target_gone(item, call) -> str | None:
    """Why the test could not run, if the target went away during or before it (TargetGone); None otherwise."""
    if call.excinfo is None:
        return None
    from .driver import TargetGone

    if not call.excinfo.errisinstance(TargetGone):
        return None
    if not _GONE_DURING:
        _GONE_DURING.append(item.name)  # the first test it hit: the later ones say "not run: ... during it"
    return str(call.excinfo.value)


def _failure_message(report) -> str:
    crash = getattr(report.longrepr, "reprcrash", None)
    text = crash.message if crash is not None else str(report.longrepr)
    return text.splitlines()[0]


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not _RESULTS:
        return
    tr = terminalreporter
    tr.section("legnet conformance")
    for r in _RESULTS:
        m = "" if r["margin_us"] is None else f"  margin {r['margin_us']:.1f} us"
        tr.write_line(f"SPEC {r['clause']:<6} {r['verdict']:<8} {r['test']}{m}  {r['detail'][:100]}")
    path = config.getoption("--legnet-results")
    if path:
        with open(path, "w") as f:
            json.dump(_RESULTS, f, indent=1)

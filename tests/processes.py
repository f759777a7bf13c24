"""Process helpers the real-time tests share: a free loopback port, waiting for a process to listen on it, and stopping
a `legnet` process as Ctrl-C does."""
import signal
import socket
import subprocess
import time


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(proc: subprocess.Popen, port: int, timeout: float = 60.0) -> None:
    """Until ``proc`` listens on TCP ``port`` (its socket table, not a probe connection, which the process would count as
    a peer). A fixed sleep is not enough: a process's start-up (imports) takes seconds on a loaded host."""
    import psutil

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"the process ended (exit {proc.returncode}) before it listened on port {port}")
        try:
            if any(c.status == psutil.CONN_LISTEN and c.laddr.port == port
                   for c in psutil.Process(proc.pid).net_connections(kind="tcp")):
                return
        except psutil.NoSuchProcess:
            continue  # poll() above says why on the next turn
        time.sleep(0.02)
    raise AssertionError(f"the process did not listen on port {port} within {timeout:g} s")


def stop(proc: subprocess.Popen):
    """SIGINT (the role prints its summary and exits), SIGKILL if it has not ended in 30 s; its (stdout, stderr)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.communicate()


def require_avr_tools() -> None:
    """Skip a test that needs the AVR toolchain and simavr when they are missing, with the install hint; under CI
    (CI=true, where .ci/run installs them) fail instead: a missing install step must not pass as skips."""
    import os

    import pytest

    from legnet.boards import avr

    missing = avr.missing_tools()
    if missing:
        message = f"AVR toolchain missing ({', '.join(missing)}): {avr.INSTALL_HINT}"
        if os.environ.get("CI") == "true":
            pytest.fail(message)
        pytest.skip(message)

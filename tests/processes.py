"""Process helpers the real-time tests share: a free loopback port, and stopping a `legnet` process as Ctrl-C does."""
import signal
import socket
import subprocess


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc: subprocess.Popen):
    """SIGINT (the role prints its summary and exits), SIGKILL if it has not ended in 30 s; its (stdout, stderr)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.communicate()

"""What every bench role shares: the id and fault options, stopping on a signal or a deadline, link-state logging."""
from __future__ import annotations

import asyncio
import signal
import time

from firmware_sim.slave import SlaveFaults
from legnet.links.transport import TransportLink
from legnet.links.url import LinkError


def parse_ids(text: str, n_max: int = 15) -> list[int]:
    """``0-5``, ``1,3,5``, ``0-2,4``."""
    ids: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, _, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi or lo)
        except ValueError:
            raise LinkError(f"--ids {text!r}: expected numbers like 0-5 or 1,3,5") from None
        if not 0 <= a <= b < n_max:
            raise LinkError(f"--ids {text!r}: slave ids must be 0..{n_max - 1}")
        ids.extend(range(a, b + 1))
    if not ids:
        raise LinkError(f"--ids {text!r}: no slave ids")
    return sorted(set(ids))


def parse_faults(items: list[str]) -> SlaveFaults:
    """``late-reply-us=N``, ``drop=P``, ``corrupt=P``, ``ignore-commands``, ``stuck-sample``."""
    f = SlaveFaults()
    for item in items or []:
        name, _, value = item.partition("=")
        try:
            if name == "late-reply-us":
                f.late_reply_ns = int(float(value) * 1000)
            elif name == "drop":
                f.drop_p = float(value)
            elif name == "corrupt":
                f.corrupt_p = float(value)
            elif name == "ignore-commands" and not value:
                f.ignore_commands = True
            elif name == "stuck-sample" and not value:
                f.stuck_sample = True
            else:
                raise ValueError
        except ValueError:
            raise LinkError(
                f"--fault {item!r}: expected late-reply-us=N, drop=P, corrupt=P, ignore-commands or stuck-sample"
            ) from None
        if not (0.0 <= f.drop_p <= 1.0 and 0.0 <= f.corrupt_p <= 1.0 and f.late_reply_ns >= 0):
            raise LinkError(f"--fault {item!r}: probabilities must be 0..1 and delays positive")
    return f


def install_stop(stop: asyncio.Event, on_stop=None) -> None:
    loop = asyncio.get_running_loop()

    def fire():
        stop.set()
        if on_stop is not None:
            on_stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, fire)
        except (NotImplementedError, RuntimeError):
            pass


async def sleep_or_stop(stop: asyncio.Event, seconds: float | None, stop_flag=None) -> None:
    if stop_flag is not None:  # an outside stop (another thread): poll it
        deadline = None if seconds is None else time.monotonic() + seconds
        while not stop.is_set() and not stop_flag() and (deadline is None or time.monotonic() < deadline):
            await asyncio.sleep(0.05)
        return
    if seconds is None:
        await stop.wait()
        return
    try:
        await asyncio.wait_for(stop.wait(), seconds)
    except asyncio.TimeoutError:
        pass


def require_came_up(*links: TransportLink) -> None:
    """A link that never came up during a run is an error (LinkError), not a run of 100 % missing samples."""
    for link in links:
        if not link.came_up:
            raise LinkError(f"{link.spec.url} never came up during the run ({link.never_up_reason()})")


async def serve_board(link: TransportLink, run, stop: asyncio.Event, duration_s, stop_flag=None, log=None,
                      close=None):
    """The one board loop of `legnet slaves`, the Python board and the emulated AVR boards alike: ``run(stop)``
    answers on ``link`` (its state reported as it changes when there is a ``log``) until ``duration_s`` passes or a
    stop; then ``close()`` (if any; its result is returned) and the link close, and a link no peer ever came up on is
    an error for both boards (require_came_up), not a summary of nothing."""
    if log is not None and link.spec.scheme == "pty":
        log(f"pty at {link.path}" + (f" (symlink {link.symlink})" if link.symlink else ""))
    result = None
    try:
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(run(stop))
            if log is not None:
                tg.create_task(link_watch(link, stop, log))
            await sleep_or_stop(stop, duration_s, stop_flag)
            stop.set()
            await task
    finally:
        if close is not None:
            result = await close()
        await link.aclose()
    require_came_up(link)
    return result


async def link_watch(link: TransportLink, stop: asyncio.Event, log) -> None:
    """Report link state changes (connecting, up, down) as they happen."""
    last = None
    while not stop.is_set():
        if link.state != last:
            last = link.state
            log(f"link {link.spec.url}: {link.state}" + (f" ({link.last_error})" if link.state == "down" and link.last_error else ""))
        await asyncio.sleep(0.05)


SILENCE_LIMIT_S = 5.0  # default --silence-limit: a role that delivered nothing for its last 5 s of link time failed


def delivery_verdict(what: str, delivered: int, run_s: float, last_s: float | None, *, expected: int | None = None,
                     min_share: float = 0.0, silence_limit_s: float = SILENCE_LIMIT_S) -> dict:
    """Whether a run delivered what a bench role exists for (a master: valid samples; a board: replies), for the
    summary's ``verdict`` and the exit status: ``{"ok", "why", ...}``. It failed when it delivered nothing at all, less
    than ``min_share`` of ``expected`` (a master: cycles x slaves), or nothing in its last ``silence_limit_s`` seconds
    of link time (0 turns that off). ``last_s``: the link time, from the run's start, of the last delivery."""
    silent = run_s - (last_s if last_s is not None else 0.0)
    share = delivered / expected if expected else None
    why = None
    if delivered == 0:
        why = f"no {what} delivered in the whole run ({run_s:.2f} s)"
    elif share is not None and share < min_share:
        why = f"{what} delivered: {100 * share:.1f} % of {expected}, below --min-share {min_share:g}"
    elif silence_limit_s > 0 and silent >= silence_limit_s:
        why = f"no {what} delivered in the last {silent:.2f} s of the run (--silence-limit {silence_limit_s:g} s)"
    verdict = {"ok": why is None, "why": why, "delivered": delivered, "silent_at_end_s": round(silent, 3)}
    if share is not None:
        verdict["share"] = round(share, 6)
    return verdict


"""A bit-level 8N1 UART receiver, sans-I/O (SPEC.md 1.5, 3.1, 4.1; the bit-level PHY of section 10).

The line is a piecewise-constant level in time: a starting level and the sorted times at which it changes. The receiver
does what every 8N1 UART does (the AVR's USART, an FTDI chip): it hunts for a falling edge (mark 1 -> space 0), checks
the start bit at its middle (a line back at mark there was a glitch: hunt again), samples the eight data bits, least
significant first, and the stop bit at their middles (1.5 .. 8.5 and 9.5 bit times after the edge), and hunts again from
the stop bit's middle. A stop bit read as space is a framing error. Nothing here knows about frames or the protocol:
whether a receiver that starts listening at an arbitrary moment ends up framing the characters that were sent is what
the bit-level tests ask of it.
"""
from __future__ import annotations

from bisect import bisect_right
from typing import NamedTuple

from .coding import CHAR_BITS

MARK, SPACE = 1, 0
START_SAMPLE = 0.5  # bit times after the falling edge: the start bit's middle
STOP_SAMPLE = CHAR_BITS - 0.5  # 9.5: the stop bit's middle


class Line(NamedTuple):
    """A line level in time: ``initial`` before the first change; ``changes`` sorted (t_ns, level), each a real change."""

    initial: int
    changes: list[tuple[int, int]]

    def level(self, t: float) -> int:
        i = bisect_right(self.changes, (t, 2))  # changes at or before t
        return self.changes[i - 1][1] if i else self.initial


class UartChar(NamedTuple):
    t_edge_ns: int  # the falling edge the receiver took as the start bit: the character's first bit as it sees it
    byte: int
    framing_ok: bool  # the stop bit read as mark


def line_from_levels(initial: int, segments) -> Line:
    """A Line from (t_ns, level) pairs in time order, dropping those that do not change the level."""
    changes: list[tuple[int, int]] = []
    level = initial
    for t, lv in segments:
        if lv != level:
            if changes and changes[-1][0] == t:
                changes.pop()  # two changes at one instant: the last wins
                level = changes[-1][1] if changes else initial
                if lv == level:
                    continue
            changes.append((t, lv))
            level = lv
    return Line(initial, changes)


def char_levels(byte: int, t_start_ns: float, bit_ns: float) -> list[tuple[int, int]]:
    """(t, level) of the ten bits of one 8N1 character starting at t_start_ns (start bit, d0..d7, stop bit)."""
    bits = [SPACE] + [(byte >> i) & 1 for i in range(8)] + [MARK]
    return [(round(t_start_ns + i * bit_ns), b) for i, b in enumerate(bits)]


def waveform(data: bytes, t_start_ns: int, bit_ns: float, idle_before: int = MARK, idle_after: int = MARK) -> Line:
    """The line of characters sent back to back from t_start_ns, with the given idle level before and after."""
    segments: list[tuple[int, int]] = [(t_start_ns, idle_before)]
    for i, byte in enumerate(data):
        segments += char_levels(byte, t_start_ns + i * CHAR_BITS * bit_ns, bit_ns)
    segments.append((round(t_start_ns + len(data) * CHAR_BITS * bit_ns), idle_after))
    return line_from_levels(idle_before, segments)


def receive(line: Line, t_from_ns: float, t_until_ns: float, bit_ns: float) -> tuple[list[UartChar], float]:
    """Characters an 8N1 receiver that starts hunting at t_from_ns decodes from the line, up to the last one whose stop
    bit it has sampled by t_until_ns. Returns them and the time to resume hunting from (after the last character, or
    just before the edge of one not finished by t_until_ns, so that a later call with more of the line decodes it)."""
    out: list[UartChar] = []
    changes = line.changes
    level = line.level
    t = t_from_ns
    i = bisect_right(changes, (t, 2))
    n = len(changes)
    while True:
        # hunt: the next change to SPACE after t whose level before it was MARK
        while i < n:
            te, lv = changes[i]
            before = changes[i - 1][1] if i else line.initial
            if lv == SPACE and before == MARK and te > t:
                break
            i += 1
        else:
            return out, max(t, t_until_ns - 1)  # an edge exactly at t_until_ns is the next window's
        if te + STOP_SAMPLE * bit_ns > t_until_ns:
            return out, te - 1  # not finished in this window
        if level(te + START_SAMPLE * bit_ns) != SPACE:  # a glitch, not a start bit
            t = te + START_SAMPLE * bit_ns
            i = bisect_right(changes, (t, 2))
            continue
        byte = 0
        for b in range(8):
            byte |= level(te + (1.5 + b) * bit_ns) << b
        t = te + STOP_SAMPLE * bit_ns
        out.append(UartChar(te, byte, level(t) == MARK))
        i = bisect_right(changes, (t, 2))

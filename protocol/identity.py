"""Network identity at no cost in airtime (SPEC.md 4.5, 6.5, 9.4; protocol 1.1).

A network is named by a 12-bit ``network_id`` that its master and its slaves share (configured, never sent). It is
carried twice, in bits that are on air anyway:

- the SEQ symbol of every sync frame is *whitened*: the master sends ``seq_whitening(network_id)[seq]`` instead of
  ``seq``, a permutation of 0..63 keyed by the network. A slave undoes it with its own network's permutation and accepts a
  sync only when the SEQ it recovers continues the cycle count it has locked on (SPEC 5.9). A foreign master's SEQ,
  undone with the wrong permutation, does not count up by one from cycle to cycle;
- the management CRC-12 (SPEC 6.5) starts from ``network_id`` instead of 0, so a foreign master's request (and a
  foreign slave's response) fails the CRC whatever its content: two CRCs of the same message with different initial
  values always differ, because the CRC register's step is invertible (the polynomial has an x^0 term).

Network 0 is the identity permutation and CRC initial value 0: on the wire it is protocol 1.0's SEQ and CRC. This module
is pure; the C firmware computes the same table with the same xorshift (the codegen emits it).
"""
from __future__ import annotations

from functools import lru_cache

NETWORK_ID_BITS = 12  # the CRC-12 register's width: every id is a distinct initial value (SPEC 6.5)
NETWORK_ID_MAX = (1 << NETWORK_ID_BITS) - 1
SEQ_VALUES = 64  # SEQ is one data symbol (SPEC 4.3)
# Network lock (SPEC 5.9): a slave answers syncs only once it has seen LOCK_SYNCS of them in consecutive cycles whose
# de-whitened SEQs count up by one. A foreign master alone on the medium could lock it only if LOCK_SYNCS consecutive
# entries of its table (cyclically) equalled LOCK_SYNCS consecutive entries of the slave's: with 6, no two of the 4096
# tables share such a window (lock_windows_shared counts them; 0 for every pair, tests/test_identity.py). With 3 (protocol
# 1.1 as first written, and gaps between the syncs allowed) 1.7 % of pairs had one, and such a pair locked every 64 cycles.
# While locked, a sync whose SEQ is out of step, or one that arrives less than half a cycle after the last, is foreign:
# ignored and counted. The lock is kept over up to LOCK_HOLD_CYCLES cycles without a sync: 32 cycles at the tolerated
# 5434 ppm drift are 0.17 cycle, so the cycle count between two syncs, rounded, is still exact (SPEC 5.5). A master sends
# LOCK_SYNCS - 1 lead-in syncs before its cycle 0 (SPEC 8.1).
LOCK_SYNCS = 6
LOCK_HOLD_CYCLES = 32
XORSHIFT_SEED = 0xACE1  # bit 15 set: seed ^ network_id is never 0 for a 12-bit id, so the xorshift never sticks


def _xorshift16(x: int) -> int:
    """Marsaglia's 16-bit xorshift with the triple (7, 9, 8): full period 65535 over the non-zero states."""
    x ^= (x << 7) & 0xFFFF
    x ^= x >> 9
    x ^= (x << 8) & 0xFFFF
    return x


def _check(network_id: int) -> None:
    if isinstance(network_id, bool) or not isinstance(network_id, int) or not 0 <= network_id <= NETWORK_ID_MAX:
        raise ValueError(f"network_id {network_id!r} outside 0..{NETWORK_ID_MAX}")


@lru_cache(maxsize=64)
def seq_whitening(network_id: int) -> tuple[int, ...]:
    """The SEQ permutation of a network (SPEC 4.5): SEQ s goes on air as data symbol ``table[s]``.

    Network 0: the identity. Otherwise a Fisher-Yates shuffle of 0..63 driven by the xorshift seeded with
    XORSHIFT_SEED ^ network_id: for i = 63 down to 1, x = xorshift16(x), j = x mod (i + 1), swap table[i] and table[j].
    """
    _check(network_id)
    table = list(range(SEQ_VALUES))
    if network_id == 0:
        return tuple(table)
    x = XORSHIFT_SEED ^ network_id
    for i in range(SEQ_VALUES - 1, 0, -1):
        x = _xorshift16(x)
        j = x % (i + 1)
        table[i], table[j] = table[j], table[i]
    return tuple(table)


@lru_cache(maxsize=64)
def seq_dewhitening(network_id: int) -> tuple[int, ...]:
    """The inverse permutation: the SEQ a slave of this network reads from data symbol v is ``table[v]``."""
    forward = seq_whitening(network_id)
    inverse = [0] * SEQ_VALUES
    for s, v in enumerate(forward):
        inverse[v] = s
    return tuple(inverse)


def crc_init(network_id: int) -> int:
    """Initial value of the management CRC-12 (SPEC 6.5): the network id itself."""
    _check(network_id)
    return network_id


def lock_windows_shared(ids=None, length: int = LOCK_SYNCS) -> list[tuple[int, int]]:
    """The pairs of network ids (among ``ids``, default all 4096) whose whitening tables share a cyclic window of
    ``length`` consecutive entries: the pairs whose master, alone on the medium, could lock the other's slaves (SPEC
    5.9). Every window is keyed by its symbols; a window two networks hold is a collision."""
    ids = range(NETWORK_ID_MAX + 1) if ids is None else ids
    owner: dict[tuple[int, ...], int] = {}
    shared = set()
    for n in ids:
        t = seq_whitening.__wrapped__(n)  # (not through the cache: it holds 64 tables)
        for s in range(SEQ_VALUES):
            w = tuple(t[(s + j) % SEQ_VALUES] for j in range(length))
            o = owner.setdefault(w, n)
            if o != n:
                shared.add((min(o, n), max(o, n)))
    return sorted(shared)


def foreign_continuations(own_id: int, foreign_id: int) -> int:
    """How many of the 64 SEQ values s a foreign master can send such that a slave of ``own_id`` reads s and s+1 as
    consecutive: the chance per sync pair that a foreign stream looks like a locked one is this over 64 (SPEC 9.4)."""
    fw, back = seq_whitening(foreign_id), seq_dewhitening(own_id)
    return sum(1 for s in range(SEQ_VALUES) if back[fw[(s + 1) % SEQ_VALUES]] == (back[fw[s]] + 1) % SEQ_VALUES)

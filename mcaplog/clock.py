"""The HLC-LLC clock offset from the link frames both ends logged, NTP-style.

Each end logs every frame it sent (direction 1) and received (direction 0) with its own clock,
raw bytes included, so the same bytes identify one frame at both ends. With
`offset = hlc_clock - llc_clock` and one-way delays d >= 0:

    hlc_rx - llc_tx = d_down + offset      llc_rx - hlc_tx = d_up - offset

Taking each direction's minimum (the frames that met the least queueing) and halving the
difference cancels the delay when the two directions' minimum delays are equal, which a
symmetric serial line gives; the minima also bound the offset whatever the delays:
-min(llc_rx - hlc_tx) <= offset <= min(hlc_rx - llc_tx).
"""

from __future__ import annotations

import bisect
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

SENT, RECEIVED = 1, 0

Frame = tuple[int, int, bytes]  # (log_time_ns, direction, raw)
COARSE_BIN_NS = 20_000_000  # wider than the jitter of a serial line, far below a sequence wrap
MAX_PAIRS_PER_FRAME = 64


@dataclass(frozen=True)
class OffsetEstimate:
    offset_ns: int  # hlc clock minus llc clock
    matched: int  # frames found at both ends (both directions)
    matched_down: int  # LLC -> HLC
    matched_up: int  # HLC -> LLC
    offset_bounds_ns: tuple[int, int]
    delay_down_ns: tuple[int, int]  # min, max one-way delay LLC -> HLC under this offset
    delay_up_ns: tuple[int, int]


def _by_raw(frames: Iterable[Frame], direction: int) -> dict[bytes, list[int]]:
    out: dict[bytes, list[int]] = {}
    for t, d, raw in frames:
        if d == direction:
            out.setdefault(raw, []).append(t)
    for times in out.values():
        times.sort()
    return out


def _match(tx: dict[bytes, list[int]], rx: dict[bytes, list[int]], guess_ns: int,
           wire_ns: dict[bytes, int]) -> list[int]:
    """rx - tx of every received frame paired with its sent twin. Frames repeat (the header's
    sequence number wraps), so each receive takes the send nearest to where the coarse
    rx - tx (`guess_ns`) puts it."""
    diffs = []
    for raw, rx_times in rx.items():
        tx_times = tx.get(raw)
        if not tx_times:
            continue
        for r in rx_times:
            target = r - guess_ns
            i = bisect.bisect_left(tx_times, target)
            best = min((tx_times[j] for j in (i - 1, i) if 0 <= j < len(tx_times)),
                       key=lambda t: abs(target - t))
            diffs.append(r - best - wire_ns.get(raw, 0))
    return diffs


def _coarse(tx: dict[bytes, list[int]], rx: dict[bytes, list[int]]) -> int | None:
    """The typical rx - tx over every pairing of equal bytes. Wrong pairings (a repeat of the
    same bytes a sequence wrap earlier or later) scatter by multiples of the repeat interval,
    while right ones pile up within the jitter, so the fullest bin wins."""
    diffs: list[int] = []
    for raw, rx_times in rx.items():
        tx_times = tx.get(raw, ())
        if not tx_times or len(tx_times) * len(rx_times) > MAX_PAIRS_PER_FRAME:
            continue  # frames this common say little and would cost quadratically
        diffs.extend(r - t for r in rx_times for t in tx_times)
    if not diffs:
        return None
    bins = Counter(d // COARSE_BIN_NS for d in diffs)
    best = max(bins.items(), key=lambda kv: (kv[1], -kv[0]))[0]
    near = sorted(d for d in diffs if abs(d // COARSE_BIN_NS - best) <= 1)
    return near[len(near) // 2]


def estimate_offset(llc_frames: Iterable[Frame], hlc_frames: Iterable[Frame],
                    baud: int | None = None) -> OffsetEstimate | None:
    """The estimate, or None when no frame was matched in each direction. With `baud`, each
    frame's own time on the wire (10 bits a byte) is taken off its delay first: the two
    directions carry frames of different sizes (74-byte sensor frames up, shorter commands
    down), and their minimum delays would otherwise differ by that much and bias the half
    difference (measured: -0.89 ms on a one-clock simulation without it)."""
    llc, hlc = list(llc_frames), list(hlc_frames)
    llc_tx, llc_rx = _by_raw(llc, SENT), _by_raw(llc, RECEIVED)
    hlc_tx, hlc_rx = _by_raw(hlc, SENT), _by_raw(hlc, RECEIVED)
    down0, up0 = _coarse(llc_tx, hlc_rx), _coarse(hlc_tx, llc_rx)
    if down0 is None or up0 is None:
        return None
    wire: dict[bytes, int] = {}
    if baud:
        for raws in (llc_tx, hlc_tx):
            for raw in raws:
                wire[raw] = len(raw) * 10 * 1_000_000_000 // baud
    down = _match(llc_tx, hlc_rx, down0, wire)
    up = _match(hlc_tx, llc_rx, up0, wire)
    lo_down, lo_up = min(down), min(up)
    offset = round((lo_down - lo_up) / 2)
    return OffsetEstimate(
        offset_ns=offset, matched=len(down) + len(up), matched_down=len(down), matched_up=len(up),
        offset_bounds_ns=(-lo_up, lo_down),
        delay_down_ns=(lo_down - offset, max(down) - offset),
        delay_up_ns=(lo_up + offset, max(up) + offset),
    )

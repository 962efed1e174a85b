"""Footfall statistics of a gait run: swing onsets, relative phases, legs in the air."""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt

from hlc.gait.cruse import LEGS, neighbour_pairs


def swing_onsets(times: npt.NDArray[np.float64], swing: npt.NDArray[np.bool_]
                 ) -> list[npt.NDArray[np.float64]]:
    """Per leg, the times at which a swing started (stance -> swing transitions)."""
    rising = swing[1:] & ~swing[:-1]
    return [times[1:][rising[:, i]] for i in range(swing.shape[1])]


def relative_phases(onsets: list[npt.NDArray[np.float64]], reference: int = 0,
                    after: float = 0.0) -> npt.NDArray[np.float64]:
    """Circular mean phase (in [0, 1)) of each leg's swing onsets within the reference leg's
    step cycles (onset to onset) that start after `after`. NaN for a leg with no onsets there."""
    ref = onsets[reference][onsets[reference] >= after]
    out = np.full(len(onsets), np.nan)
    if len(ref) < 2:
        return out
    for i, times in enumerate(onsets):
        angles = []
        for a, b in itertools.pairwise(ref):
            inside = times[(times >= a) & (times < b)]
            angles += [2.0 * np.pi * (t - a) / (b - a) for t in inside]
        if angles:
            mean = np.angle(np.mean(np.exp(1j * np.asarray(angles))))
            out[i] = (mean / (2.0 * np.pi)) % 1.0
    return out


def phase_distance(a: float, b: float) -> float:
    """Distance between two phases on the unit circle, in [0, 0.5]."""
    d = abs(a - b) % 1.0
    return float(min(d, 1.0 - d))


def mean_swinging(swing: npt.NDArray[np.bool_]) -> float:
    """The mean number of legs in swing at once."""
    return float(swing.sum(axis=1).mean())


def neighbour_overlap(swing: npt.NDArray[np.bool_]) -> list[tuple[str, str, int]]:
    """Neighbouring leg pairs that were ever in swing together, with the number of samples."""
    out = []
    for a, b in neighbour_pairs():
        n = int((swing[:, a] & swing[:, b]).sum())
        if n:
            out.append((LEGS[a], LEGS[b], n))
    return out

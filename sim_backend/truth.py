"""The plant's truth as fixed-size rows in a preallocated ring, for the logger to take.

The simulated plant knows what the controller can only estimate: the body pose, the joint
state, the air in every chamber, the contact forces. `TruthRecorder` keeps it as one float64
row per sample in a ring of `capacity` rows allocated up front; the plant writes a row every
`sim.truth_hz` (never more than once per mechanics step) and a consumer (the MCAP logger,
tests, tools) drains them. The layout (`TruthLayout`) names every column, so the
logger can build its schemas (`/sim/body` is columns `body_pose`) without knowing the plant.

One producer, one consumer, no lock: the producer never waits. A consumer more than
`capacity` rows behind finds the oldest overwritten and they are counted in `dropped`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TruthLayout:
    """Column ranges of a truth row: `fields` is ((name, width), ...) in row order."""

    fields: tuple[tuple[str, int], ...]

    @classmethod
    def for_robot(cls, joints: int, valves: int, legs: int) -> TruthLayout:
        return cls((
            ("tick", 1),  # scheduler tick of the sample (the plant's time)
            ("body_pose", 6),  # x, y, z (m, world), roll, pitch, yaw (rad): the contract's /sim/body
            ("body_velocity", 6),  # vx, vy, vz (m/s), wx, wy, wz (rad/s), world
            ("joint_angles", joints),  # rad, config order
            ("joint_velocities", joints),  # rad/s
            ("joint_torques", joints),  # N m applied by the air over the step
            ("chamber_pressures", valves),  # Pa gauge, joint-major: (extensor, flexor) per joint
            ("foot_forces", 3 * legs),  # N, world frame, leg-major (fx, fy, fz per leg)
            ("contacts", legs),  # 1.0 where the foot touches ground or terrain
        ))

    @property
    def width(self) -> int:
        return sum(w for _, w in self.fields)

    def slices(self) -> dict[str, slice]:
        out: dict[str, slice] = {}
        start = 0
        for name, w in self.fields:
            out[name] = slice(start, start + w)
            start += w
        return out


class TruthRecorder:
    """A ring of `capacity` truth rows. `row()` gives the next row to fill, `commit()`
    publishes it; `drain()` takes everything published and not yet taken."""

    def __init__(self, layout: TruthLayout, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.layout = layout
        self.columns = layout.slices()
        self.capacity = capacity
        self._rows = np.zeros((capacity, layout.width), dtype=np.float64)
        self.pushed = 0  # written by the producer only
        self._taken = 0  # written by the consumer only
        self._lost = 0

    def row(self) -> FloatArray:
        """The row the next `commit` publishes (a view into the ring: fill it in place)."""
        row: FloatArray = self._rows[self.pushed % self.capacity]
        return row

    def commit(self) -> None:
        self.pushed += 1  # last: the row is complete before the consumer can see it

    @property
    def pending(self) -> int:
        return min(self.pushed - self._taken, self.capacity)

    @property
    def dropped(self) -> int:
        """Rows overwritten before anyone took them (so far, and still pending)."""
        return self._lost + max(0, self.pushed - self.capacity - self._taken)

    def drain(self) -> FloatArray:
        """Copies of the pending rows, oldest first, shape (n, width). Not real-time."""
        pushed = self.pushed
        if pushed - self._taken > self.capacity:
            self._lost += pushed - self.capacity - self._taken
            self._taken = pushed - self.capacity
        start = self._taken
        idx = (start + np.arange(pushed - start)) % self.capacity
        rows: FloatArray = self._rows[idx]  # fancy indexing copies
        # rows the producer overwrote while we copied them (it was a whole ring ahead) are torn
        torn = max(0, self.pushed - self.capacity - start)
        if torn:
            self._lost += min(torn, len(rows))
            rows = rows[torn:]
        self._taken = pushed
        return rows

    def column(self, rows: FloatArray, name: str) -> FloatArray:
        """The named columns of drained `rows`."""
        out: FloatArray = rows[:, self.columns[name]]
        return out

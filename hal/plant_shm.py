"""The shared memory between the LLC and a plant process (`hal.plant_process`,
`sim_backend.plant_server`): what the LLC wrote to the valves, tick-stamped, and what the plant's
sensors read, stamped with the tick they are of.

One file mapped by both processes (`hal.plant.path`, in /dev/shm by default), of int64 words:

    header (HEADER_WORDS)   magic, version, the run's shape, the two sides' state and progress
    edges (2 x capacity)    a ring of (tick, mask): each change of the valve mask, in tick order
    samples (channels)      every ADC channel's counts at `PLANT_TICK`
    truth (2 + 6 + joints)  a sequence count, the tick, the body pose and the joint angles
                            (float64): the plant's truth for a judge (`TruthView`), not the LLC's

One writer per word: the LLC writes the ring, `EDGES_WRITTEN`, `LLC_TICK`, `LLC_STATE` and
`TIME0_NS`; the plant the samples, the truth, `PLANT_TICK`, `PLANT_STATE` and `PLANT_PID`. The
truth block is many words: its count is odd while the plant writes it (a seqlock), and a
reader takes it again until it read one even count on both sides. A word is one
aligned 8-byte store, which x86-64 and AArch64 make atomic; the writer stores an edge before the
count that publishes it, and a reader loads the count before the edges it covers (x86-64 keeps
stores and loads in program order; this module is not for weaker memory models). Nothing waits
on anything: the LLC's write is a few stores, its read a few loads.

Why a file and not `multiprocessing.shared_memory`: before Python 3.13 an attaching process
registers the segment with its resource tracker, which unlinks it when that process exits —
the LLC would delete the plant's memory (CPython gh-82300).
"""

from __future__ import annotations

import contextlib
import mmap
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hal.errors import HalError

if TYPE_CHECKING:
    from config.schema import Robot3Config

MAGIC = 0x5233_504C_414E_5421  # "R3PLANT!"
VERSION = 1
HEADER_WORDS = 16
# header words
(W_MAGIC, W_VERSION, W_TICK_HZ, W_VALVES, W_CHANNELS, W_CAPACITY, W_LLC_STATE, W_LLC_TICK,
 W_EDGES_WRITTEN, W_TIME0_NS, W_PLANT_STATE, W_PLANT_TICK, W_PLANT_PID, W_SAMPLES_WRITTEN,
 W_JOINTS) = range(15)
POSE = 6  # x, y, z, roll, pitch, yaw
# LLC_STATE (STOPPED: the safe state written from outside the tick, the tick loop has ended or
# is ending; the plant no longer takes a quiet LLC for a stalled one)
LLC_NONE, LLC_OPEN, LLC_CLOSED, LLC_STOPPED = 0, 1, 2, 3
# PLANT_STATE
PLANT_STARTING, PLANT_SERVING, PLANT_DONE, PLANT_FAILED = 0, 1, 2, 3
NO_TICK = -1


@dataclass(frozen=True)
class PlantShape:
    """What both sides must agree on."""

    tick_hz: int
    valves: int
    channels: int
    capacity: int  # edges the ring holds
    joints: int = 24

    def words(self) -> int:
        return HEADER_WORDS + 2 * self.capacity + self.channels + 2 + POSE + self.joints


def plant_shape(cfg: Robot3Config) -> PlantShape:
    """The shape a run of `cfg` has (both sides build it from their config)."""
    return PlantShape(cfg.llc.tick_hz, cfg.robot.valves, cfg.robot.adc.channels, cfg.hal.plant.capacity,
                      len(cfg.robot.joints))


class TruthView:
    """The plant's truth as a judge reads it (`hlc.figures`: `body_pose()` and `q`), from the
    shared file of a plant in another process; read whole at each call."""

    def __init__(self, memory: PlantMemory) -> None:
        self.memory = memory

    def body_pose(self) -> tuple[float, ...]:
        return self.memory.read_truth()[1]

    @property
    def q(self) -> list[float]:
        return self.memory.read_truth()[2]

    @property
    def plant_time_s(self) -> float:
        """The plant's time of the truth (its own clock: the LLC's tick 0 is its 0)."""
        return self.memory.read_truth()[0] / self.memory.shape.tick_hz


class PlantMemory:
    """The mapped file, as int64 words (`words`), and the offsets of its two arrays."""

    def __init__(self, path: str, fd: int, mapped: mmap.mmap, shape: PlantShape, owner: bool) -> None:
        self.path = path
        self._fd = fd
        self._map = mapped
        self._view = memoryview(mapped)
        self.words = self._view.cast("q")
        self.shape = shape
        self.owner = owner  # the plant: it made the file and removes it
        self.edges = HEADER_WORDS  # edge i: words[edges + 2 (i % capacity)], then its mask
        self.samples = HEADER_WORDS + 2 * shape.capacity  # channel c: words[samples + c]
        self.floats = self._view.cast("d")  # the same words, for the truth's float64s
        self.truth = self.samples + shape.channels  # sequence count, tick, pose, joint angles

    @classmethod
    def create(cls, path: str, shape: PlantShape) -> PlantMemory:
        """The plant's side: a fresh file (an old one at `path` is replaced), zeroed, with the
        shape in its header and both sides' state at their start."""
        if shape.capacity < 1 or shape.channels < 1 or not 1 <= shape.valves <= 63:
            raise HalError(f"plant memory: a shape no LLC can use: {shape}")
        tmp = f"{path}.{os.getpid()}.tmp"
        try:
            fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        except OSError as exc:
            raise HalError(f"plant memory: cannot create {path}: {exc.strerror}") from None
        try:
            os.ftruncate(fd, 8 * shape.words())
            mapped = mmap.mmap(fd, 8 * shape.words())
        except OSError:
            os.close(fd)
            os.unlink(tmp)
            raise
        memory = cls(path, fd, mapped, shape, owner=True)
        w = memory.words
        w[W_VERSION], w[W_TICK_HZ], w[W_VALVES] = VERSION, shape.tick_hz, shape.valves
        w[W_CHANNELS], w[W_CAPACITY], w[W_JOINTS] = shape.channels, shape.capacity, shape.joints
        w[W_LLC_TICK] = w[W_PLANT_TICK] = NO_TICK
        w[W_PLANT_PID] = os.getpid()
        w[W_MAGIC] = MAGIC  # last: an LLC that attaches sees a whole header or none
        os.replace(tmp, path)  # an LLC never maps a half-made file
        return memory

    @classmethod
    def attach(cls, path: str, expected: PlantShape) -> PlantMemory:
        """The LLC's side: the plant's file, refused unless its header is this run's shape (the
        error names the field, what this LLC expects and what the plant has)."""
        try:
            fd = os.open(path, os.O_RDWR)
        except FileNotFoundError:
            raise HalError(f"plant: no plant process at {path} (start one: robot3 plant)") from None
        except OSError as exc:
            raise HalError(f"plant: cannot open {path}: {exc}") from None
        try:
            size = os.fstat(fd).st_size
            if size < 8 * HEADER_WORDS:
                raise HalError(f"plant: {path} is {size} bytes, not a plant's memory")
            mapped = mmap.mmap(fd, size)
        except (OSError, HalError):
            os.close(fd)
            raise
        memory = cls(path, fd, mapped, expected, owner=False)
        w = memory.words
        try:
            if w[W_MAGIC] != MAGIC or w[W_VERSION] != VERSION:
                raise HalError(f"plant: {path} is not a version {VERSION} plant memory "
                               f"(magic {w[W_MAGIC]:#x}, version {w[W_VERSION]})")
            for word, name, want in ((W_TICK_HZ, "tick_hz", expected.tick_hz),
                                     (W_VALVES, "valves", expected.valves),
                                     (W_CHANNELS, "channels", expected.channels),
                                     (W_JOINTS, "joints", expected.joints)):
                if w[word] != want:
                    raise HalError(f"plant: the plant at {path} runs {name} {w[word]}, this LLC {want}")
            shape = PlantShape(expected.tick_hz, expected.valves, expected.channels, w[W_CAPACITY],
                               expected.joints)
            if size != 8 * shape.words():
                raise HalError(f"plant: {path} is {size} bytes, not the size its header gives")
        except HalError:
            memory.close()
            raise
        memory.shape = shape
        memory.samples = HEADER_WORDS + 2 * shape.capacity
        memory.truth = memory.samples + shape.channels
        return memory

    # ---- the truth block (a judge's view; not the tick path) --------------------------------
    def write_truth(self, tick: int, pose: tuple[float, ...], angles: list[float]) -> None:
        """The plant's side."""
        w, f, base = self.words, self.floats, self.truth
        w[base] += 1  # odd: being written
        w[base + 1] = tick
        for i, v in enumerate(pose):
            f[base + 2 + i] = v
        for j, v in enumerate(angles):
            f[base + 2 + POSE + j] = v
        w[base] += 1  # even: whole

    def read_truth(self) -> tuple[int, tuple[float, ...], list[float]]:
        """(tick, body pose, joint angles) as the plant last wrote them, whole."""
        w, f, base = self.words, self.floats, self.truth
        joints = self.shape.joints
        while True:
            seq = w[base]
            if seq & 1:
                continue
            tick = w[base + 1]
            pose = tuple(f[base + 2 : base + 2 + POSE])
            angles = list(f[base + 2 + POSE : base + 2 + POSE + joints])
            if w[base] == seq:
                return tick, pose, angles

    def close(self) -> None:
        """Unmap (and, the plant's, remove the file). Safe to call twice."""
        if self._fd < 0:
            return
        self.words.release()
        self.floats.release()
        self._view.release()
        self._map.close()
        os.close(self._fd)
        self._fd = -1
        if self.owner:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)

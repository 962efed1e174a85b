"""The ends of the emulated duplex line, as transports the daemons' shells write and read."""

from __future__ import annotations

from llc.clock import VirtualTime
from protocol.emulator import EmulatedLine
from protocol.transport import Buffer, Transport


class LineEnd(Transport):
    """One end of the emulated duplex line, at the timeline's virtual time."""

    def __init__(self, name: str, tx: EmulatedLine, rx: EmulatedLine, clock: VirtualTime) -> None:
        super().__init__(name)
        self.tx, self.rx, self.clock = tx, rx, clock
        self._held = b""  # delivered but not yet read (reads are bounded by max_bytes)

    def _write(self, data: Buffer) -> int:
        return self.tx.write(self.clock.now_ns, bytes(data))

    def _read(self, max_bytes: int) -> bytes:
        held = self._held + self.rx.read(self.clock.now_ns)
        self._held = held[max_bytes:]
        return held[:max_bytes]

    def _close(self) -> None:
        pass

"""`canopen`: the valves and analog inputs on a CiA 401 generic I/O module over CAN, through
python-can and the `canopen` package. THE REDUCED-RATE INDUSTRIAL PATH: CAN cannot carry the
robot's 8 kHz tick (see "Bus time" below), so this backend declares a `max_tick_hz` computed
from the bit rate and the scheduler refuses a faster tick (`check`, one clear message).

Process data (CiA 401 objects, one module at `[hal.canopen] node_id`):
- outputs: 0x6200 "write output 8-bit", sub k+1 = valves 8k .. 8k+7 (bit i of byte k = valve
  8k+i); the 48 valves are 6 bytes in ONE RPDO (number `rpdo`, COB-ID 0x200 + node_id for
  RPDO1, the predefined connection set), transmission type 255 (the module applies it on
  receipt, no SYNC wait). A write whose mask equals the last one sent sends nothing (the module
  holds its outputs); a safe-state write (tick -1) always goes out. The frame is preallocated
  and sent with python-can's `send(timeout=0)`: non-blocking, a full transmit queue raises
  (can.CanError) and becomes one HalError through the base class.
- inputs: 0x6401 "read analog input 16-bit" (INTEGER16), sub c+1 = channel c, four a TPDO:
  42 channels are 11 TPDOs, numbers `tpdo_first` .. `tpdo_first` + 10, transmission type 1
  (sent by the module on every SYNC). ASSUMED: the module accepts that many TPDOs with
  manufacturer mapping (CiA 301 allows 512; many modules have 4 to 16). The predefined set
  gives COB-IDs only to TPDO1..4 (0x180/0x280/0x380/0x480 + node_id); ASSUMED for TPDO p > 4
  (no standard): the COB-ID of TPDO ((p - 1) % 4) + 1 of node node_id + (p - 1) // 4, the
  "next node-ID" convention of several bus couplers; `tpdo_cob_ids` overrides them all.
- counts: CiA 401 values are left-justified. ASSUMED per module: the 16 bits read as unsigned
  (`analog_signed` false) hold the count in their top bits, count = value >> (16 - bits); a
  module whose unipolar full scale is 0..0x7FFF needs `analog_signed` true and
  `analog_shift` = 15 - bits (negative values clip to 0). Results clip to 0 .. 2^bits - 1. The
  conversion is one lookup in a 65536-entry table built at construction.
  The TPDOs are decoded in the `canopen` Network's receive thread (a PdoMap callback) into a
  preallocated list; `read_channels` only copies from it (no blocking, no waiting for the bus).

SYNC (`sync_period_s`):
- 0 (default): the backend sends one SYNC at the end of every `read_channels`, so the module
  samples in lockstep with the tick and the values read in tick k are the ones sampled at the
  SYNC of tick k - 1: all channels every tick, one tick old.
- > 0: canopen's SyncProducer (`network.sync.start`, a python-can cyclic task: a kernel BCM job
  on socketcan) at that period, started at open and stopped at close; reads return the latest
  values, refreshed once a SYNC period (`samples_all_channels_each_tick` false).
A read raises HalError when no TPDO has arrived during the last `stale_reads` reads (a dead
module or a cut bus must not look like frozen joints); 0 disables it.

Bus time (worst-case bit stuffing, 11-bit identifiers, with the 3-bit intermission: a frame of
n data bytes is 55 + 10 n bits, Davis et al. 2007): RPDO 115 bits, SYNC 55, a 4-channel TPDO
135; with 42 channels a cycle (RPDO + SYNC + 10 x 135 + one 2-channel TPDO of 95) is 1615
bits, 1.6 ms at 1 Mbit/s. The bus may be loaded to `max_bus_load` (default 0.5: headroom for
SDO, heartbeat, EMCY and retransmission) of its bit rate, so
    sync_period_s = 0: max_tick_hz = floor(max_bus_load * bitrate / cycle_bits)
                       (1 Mbit/s: 309 Hz, 500 kbit/s: 154 Hz with 42 channels)
    sync_period_s > 0: max_tick_hz = floor((max_bus_load * bitrate - (55 + tpdo_bits) /
                       sync_period_s) / 115)   (the RPDO may go out every tick)
This ignores the module's own reaction time and the host's CAN driver latency (unmeasured).

Open (not real-time; blocks up to `sdo_timeout_s` per SDO transfer): the bus (`bus_factory`,
injected), a canopen Network (its receive thread), the module as a RemoteNode with the EDS at
`eds` or ("") the built-in minimal CiA 401 dictionary `cia401_object_dictionary`. The PDOs are
mapped locally in any case; with `sdo_setup` (default) the module is also configured by SDO in
PRE-OPERATIONAL: the PDO communication and mapping parameters above, 0x6206 "error mode output"
= 0xFF and 0x6207 "error value output" = 0x00 for every output byte, and (with `heartbeat_ms` >
0) its heartbeat consumer 0x1016 sub 1 = master `master_node_id`, 3 x heartbeat_ms. Then the
master heartbeat (COB-ID 0x700 + master_node_id, state OPERATIONAL) starts, NMT start
(OPERATIONAL), SYNC starts, and the base class writes all outputs 0. Without `sdo_setup` the
module must already be configured that way (its own tool or a DCF); nothing is checked by SDO.

Safe state: all 48 outputs 0, written at open, on close and on every error (the base class).
Close then stops SYNC, sends NMT `close_state` (PRE-OPERATIONAL by default, STOPPED also
allowed), stops the heartbeat and disconnects. Hardware safe state: a CiA 401 module applies
its error values (0x6206/0x6207) on a device failure, which (CiA 301/401, via 0x1029's default
"communication error: change to pre-operational") includes a heartbeat consumer timeout and
NMT stop. So `has_hardware_safe_state` is true only with `sdo_setup` and `heartbeat_ms` > 0:
then the module itself de-energizes the valves within 3 heartbeat periods of the process dying
or the bus breaking. UNVERIFIED (no module here; the tests run against canopen's LocalNode):
that a given module honours 0x6206/0x6207 on heartbeat loss and on NMT stop/pre-operational
(its 0x1029 may be set otherwise, and the error value may also apply on NMT pre-op, which is
what close sends: harmless, outputs are already 0), the TPDO count and COB-ID scheme above,
the left-justification and range of its 0x6401 values, and the bus-time figures on real
hardware.
"""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Self

import can
import canopen
from canopen import objectdictionary as od

from config.schema import CanopenConfig
from hal.base import Capabilities, Hal
from hal.errors import HalCapabilityError, HalError

if TYPE_CHECKING:
    from config.schema import Robot3Config

CHANNELS_PER_TPDO = 4  # 4 x INTEGER16 = the 8 bytes of one CAN frame
MAX_OUTPUT_BYTES = 8  # one RPDO carries at most 8 bytes of 0x6200
SYNC_COB_ID = 0x80
_NOTIFIER_CYCLE_S = 0.05  # the receive thread's recv timeout: how long disconnect may wait


# ---- bus time -----------------------------------------------------------------------------
def frame_bits(data_bytes: int) -> int:
    """Worst-case length of a standard (11-bit identifier) CAN 2.0 frame with `data_bytes`
    bytes, bit stuffing and the 3-bit intermission: 55 + 10 n (Davis, Burns, Bril, Lukkien
    2007: 47 + 8 n + floor((34 + 8 n - 1) / 4))."""
    return 47 + 8 * data_bytes + (34 + 8 * data_bytes - 1) // 4


def tpdo_channel_counts(channels: int) -> list[int]:
    """How many 0x6401 channels each input TPDO carries: 4, 4, ..., the rest."""
    return [min(CHANNELS_PER_TPDO, channels - i) for i in range(0, channels, CHANNELS_PER_TPDO)]


def max_tick_hz(cfg: CanopenConfig, channels: int, valves: int) -> int:
    """The fastest tick the bus carries within `max_bus_load` (module docstring)."""
    rpdo_bits = frame_bits((valves + 7) // 8)
    input_bits = frame_bits(0) + sum(frame_bits(2 * n) for n in tpdo_channel_counts(channels))
    budget = cfg.max_bus_load * cfg.bitrate
    if cfg.sync_period_s == 0.0:
        return int(budget // (rpdo_bits + input_bits))
    return max(0, int((budget - input_bits / cfg.sync_period_s) // rpdo_bits))


def _pdo_cob_id(base: int, number: int, node_id: int) -> int:
    """COB-ID of PDO `number` (1-based): the predefined set for 1..4, then the next node-IDs."""
    return base + 0x100 * ((number - 1) % 4) + node_id + (number - 1) // 4


# ---- the built-in object dictionary -------------------------------------------------------
def _var(name: str, index: int, sub: int, dtype: int, access: str = "rw", default: int | None = 0,
         mappable: bool = False) -> od.ODVariable:
    v = od.ODVariable(name, index, sub)
    v.data_type = dtype
    v.access_type = access
    v.default = default
    v.pdo_mappable = mappable
    return v


def _array(name: str, index: int, count: int, dtype: int, access: str, default: int | None,
           mappable: bool = False) -> od.ODArray:
    arr = od.ODArray(name, index)
    arr.add_member(_var("Highest sub-index supported", index, 0, od.UNSIGNED8, "const", count))
    for sub in range(1, count + 1):
        arr.add_member(_var(f"{name} {sub}", index, sub, dtype, access, default, mappable))
    return arr


def _pdo_records(d: od.ObjectDictionary, comm: int, mapping: int, label: str) -> None:
    rec = od.ODRecord(f"{label} communication parameter", comm)
    rec.add_member(_var("Highest sub-index supported", comm, 0, od.UNSIGNED8, "const", 6))
    rec.add_member(_var("COB-ID", comm, 1, od.UNSIGNED32, "rw", 0x80000000))
    rec.add_member(_var("Transmission type", comm, 2, od.UNSIGNED8, "rw", 255))
    rec.add_member(_var("Inhibit time", comm, 3, od.UNSIGNED16, "rw", 0))
    rec.add_member(_var("Event timer", comm, 5, od.UNSIGNED16, "rw", 0))
    rec.add_member(_var("SYNC start value", comm, 6, od.UNSIGNED8, "rw", 0))
    d.add_object(rec)
    m = od.ODRecord(f"{label} mapping parameter", mapping)
    m.add_member(_var("Number of mapped objects", mapping, 0, od.UNSIGNED8, "rw", 0))
    for sub in range(1, 9):
        m.add_member(_var(f"Mapped object {sub}", mapping, sub, od.UNSIGNED32, "rw", 0))
    d.add_object(m)


def cia401_object_dictionary(valves: int, channels: int, rpdo: int = 1, tpdo_first: int = 1,
                             ) -> od.ObjectDictionary:
    """The minimal CiA 401 dictionary this backend needs (used when `eds` is ""): device
    type, heartbeat, the one RPDO and the input TPDOs, 0x6200, 0x6206, 0x6207, 0x6401."""
    d = od.ObjectDictionary()  # type: ignore[no-untyped-call]
    n_out, n_tpdo = (valves + 7) // 8, len(tpdo_channel_counts(channels))
    # CiA 401 device type: profile 401, additional info digital outputs (bit 17) + analog in (bit 18)
    d.add_object(_var("Device type", 0x1000, 0, od.UNSIGNED32, "ro", 0x00060191))
    d.add_object(_array("Consumer heartbeat time", 0x1016, 1, od.UNSIGNED32, "rw", 0))
    d.add_object(_var("Producer heartbeat time", 0x1017, 0, od.UNSIGNED16, "rw", 0))
    _pdo_records(d, 0x1400 + rpdo - 1, 0x1600 + rpdo - 1, f"RPDO{rpdo}")
    for p in range(tpdo_first, tpdo_first + n_tpdo):
        _pdo_records(d, 0x1800 + p - 1, 0x1A00 + p - 1, f"TPDO{p}")
    d.add_object(_array("Write output 8-bit", 0x6200, n_out, od.UNSIGNED8, "rw", 0, mappable=True))
    d.add_object(_array("Error mode output 8-bit", 0x6206, n_out, od.UNSIGNED8, "rw", 0xFF))
    d.add_object(_array("Error value output 8-bit", 0x6207, n_out, od.UNSIGNED8, "rw", 0))
    d.add_object(_array("Read analog input 16-bit", 0x6401, channels, od.INTEGER16, "ro", 0,
                        mappable=True))
    return d


def count_table(bits: int, shift: int, signed: bool) -> list[int]:
    """Raw 16-bit pattern (0..65535, as on the wire) -> ADC count, clipped to 0..2^bits - 1."""
    top = (1 << bits) - 1
    table = []
    for raw in range(65536):
        value = raw - 65536 if signed and raw >= 32768 else raw
        table.append(min(top, max(0, value) >> shift))
    return table


BusFactory = Callable[[CanopenConfig], can.BusABC]


def _default_bus(cfg: CanopenConfig) -> can.BusABC:
    return can.Bus(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate)


class CanopenIO(Hal):
    name = "canopen"

    def __init__(self, cfg: CanopenConfig, channels: int, valves: int, adc_bits: int = 12,
                 bus_factory: BusFactory | None = None) -> None:
        super().__init__()
        n_out = (valves + 7) // 8
        if not 1 <= n_out <= MAX_OUTPUT_BYTES:
            raise HalError(f"canopen: {valves} valves do not fit one RPDO (at most {8 * MAX_OUTPUT_BYTES})")
        if not 0 <= channels <= 254:
            raise HalError(f"canopen: {channels} analog channels exceed 0x6401's 254 sub-indices")
        if adc_bits > 16:
            raise HalError(f"canopen: robot.adc.bits {adc_bits} exceeds the 16 bits of a CiA 401 "
                           "0x6401 value")
        shift = 16 - adc_bits if cfg.analog_shift == -1 else cfg.analog_shift
        counts = tpdo_channel_counts(channels)
        if cfg.tpdo_cob_ids:
            if len(cfg.tpdo_cob_ids) != len(counts):
                raise HalError(f"canopen: hal.canopen.tpdo_cob_ids has {len(cfg.tpdo_cob_ids)} COB-IDs "
                               f"for {len(counts)} input TPDOs ({channels} channels, 4 a TPDO)")
            tpdo_cobs = list(cfg.tpdo_cob_ids)
        else:
            last = cfg.tpdo_first + len(counts) - 1
            if counts and cfg.node_id + (last - 1) // 4 > 127:
                raise HalError(f"canopen: TPDO{last} of node {cfg.node_id} would use node-ID "
                               f"{cfg.node_id + (last - 1) // 4} (> 127); set hal.canopen.tpdo_cob_ids")
            tpdo_cobs = [_pdo_cob_id(0x180, cfg.tpdo_first + i, cfg.node_id) for i in range(len(counts))]
        rpdo_cob = _pdo_cob_id(0x200, cfg.rpdo, cfg.node_id)
        used = [SYNC_COB_ID, rpdo_cob, *tpdo_cobs, 0x580 + cfg.node_id, 0x600 + cfg.node_id,
                0x700 + cfg.node_id, 0x700 + cfg.master_node_id]
        if len(set(used)) != len(used):
            raise HalError(f"canopen: COB-IDs collide: {[hex(c) for c in used]}")
        self.cfg = cfg
        self.channels = channels
        self.valves = valves
        self.rpdo_cob_id = rpdo_cob
        self.tpdo_cob_ids = tpdo_cobs
        self._counts = counts
        self._n_out = n_out
        self._table = count_table(adc_bits, shift, cfg.analog_signed)
        self._bus_factory = _default_bus if bus_factory is None else bus_factory
        hz = max_tick_hz(cfg, channels, valves)
        if hz < 1:
            raise HalError(f"canopen: the input traffic alone exceeds {cfg.max_bus_load:.0%} of "
                           f"{cfg.bitrate} bit/s (lengthen hal.canopen.sync_period_s)")
        self._caps = Capabilities(
            analog_channels=channels, adc_bits=adc_bits, digital_outputs=valves, max_tick_hz=hz,
            max_channels_per_slot=channels, samples_all_channels_each_tick=cfg.sync_period_s == 0.0,
            has_hardware_safe_state=cfg.sdo_setup and cfg.heartbeat_ms > 0)
        self.latest = [0] * channels  # written by the receive thread, copied by reads
        self.rx_pdos = 0  # TPDOs received (any of ours)
        self.tx_rpdos = 0  # RPDO frames sent
        self.network: Any = None
        self.node: Any = None
        self._bus: can.BusABC | None = None
        self._heartbeat: Any = None
        self._out = can.Message(arbitration_id=rpdo_cob, is_extended_id=False, data=bytearray(n_out))
        self._sync = can.Message(arbitration_id=SYNC_COB_ID, is_extended_id=False, data=b"")
        self._lock: Any = contextlib.nullcontext()
        self._written = -1
        self._rx_seen = 0
        self._quiet_reads = 0

    @classmethod
    def from_config(cls, cfg: Robot3Config) -> Self:
        return cls(cfg.hal.canopen, cfg.robot.adc.channels, cfg.robot.valves, cfg.robot.adc.bits)

    @property
    def capabilities(self) -> Capabilities:
        return self._caps

    def check(self, tick_hz: int, max_channels_per_slot: int, every_tick: bool) -> None:
        try:
            super().check(tick_hz, max_channels_per_slot, every_tick)
        except HalCapabilityError as exc:
            if tick_hz <= self._caps.max_tick_hz:
                raise
            mode = ("one SYNC, the RPDO and the TPDOs every tick" if self.cfg.sync_period_s == 0.0
                    else "the RPDO every tick, SYNC and TPDOs every sync_period_s")
            raise HalCapabilityError(
                f"{exc}: CAN at {self.cfg.bitrate} bit/s cannot carry {mode} faster within "
                f"{self.cfg.max_bus_load:.0%} bus load ({self.channels} channels in "
                f"{len(self._counts)} TPDOs); this is the reduced-rate industrial path, "
                f"set llc.tick_hz <= {self._caps.max_tick_hz}") from None

    # ---- not real-time ----------------------------------------------------------------
    def _do_open(self) -> None:
        cfg = self.cfg
        dictionary: Any = cfg.eds or cia401_object_dictionary(self.valves, self.channels, cfg.rpdo,
                                                              cfg.tpdo_first)
        self._bus = self._bus_factory(cfg)
        network = canopen.Network(self._bus)
        network.NOTIFIER_CYCLE = _NOTIFIER_CYCLE_S
        self.network = network
        self._lock = network.send_lock
        node = canopen.RemoteNode(cfg.node_id, dictionary)
        node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
        network.add_node(node)
        self.node = node
        network.connect()
        rpdo = self._map(node.rpdo, cfg.rpdo, "RPDO", 0x6200, range(1, self._n_out + 1), 8)
        rpdo.cob_id, rpdo.trans_type = self.rpdo_cob_id, 255
        tpdos = []
        for i, n in enumerate(self._counts):
            first = CHANNELS_PER_TPDO * i + 1
            tpdo = self._map(node.tpdo, cfg.tpdo_first + i, "TPDO", 0x6401, range(first, first + n), 16)
            tpdo.cob_id, tpdo.trans_type = self.tpdo_cob_ids[i], 1
            tpdo.add_callback(self._receiver(first - 1, n))
            tpdos.append(tpdo)
        if cfg.sdo_setup:
            node.nmt.state = "PRE-OPERATIONAL"
            rpdo.save()
            for tpdo in tpdos:
                tpdo.save()
            for k in range(1, self._n_out + 1):
                node.sdo[0x6206][k].raw = 0xFF  # every output takes its error value on a failure
                node.sdo[0x6207][k].raw = 0x00  # and that value is off
            if cfg.heartbeat_ms > 0:
                node.sdo[0x1016][1].raw = cfg.master_node_id << 16 | 3 * cfg.heartbeat_ms
        for tpdo in tpdos:
            tpdo.subscribe()  # (save() subscribed them already; subscribing twice is a no-op)
        if cfg.heartbeat_ms > 0:
            self._heartbeat = network.send_periodic(0x700 + cfg.master_node_id, bytes([0x05]),
                                                    cfg.heartbeat_ms / 1000.0)
        node.nmt.state = "OPERATIONAL"
        self._written = -1
        self._rx_seen, self._quiet_reads = self.rx_pdos, 0
        if cfg.sync_period_s > 0.0:
            network.sync.start(cfg.sync_period_s)

    @staticmethod
    def _map(pdos: Any, number: int, kind: str, index: int, subs: range, bits: int) -> Any:
        try:
            pdo = pdos.map[number]
        except KeyError:
            raise HalError(f"canopen: the object dictionary has no {kind}{number} "
                           f"(0x{(0x1400 if kind == 'RPDO' else 0x1800) + number - 1:04X})") from None
        pdo.clear()
        for sub in subs:
            var = pdo.add_variable(index, sub)
            if var is None or var.length != bits:
                raise HalError(f"canopen: the object dictionary has no {bits}-bit 0x{index:04X} sub {sub} "
                               f"to map into {kind}{number}")
        pdo.enabled = True
        pdo.rtr_allowed = False
        return pdo

    def _receiver(self, first: int, n: int) -> Callable[[Any], None]:
        unpack = struct.Struct(f"<{n}H").unpack_from
        size, table, latest = 2 * n, self._table, self.latest

        def on_tpdo(pdo: Any) -> None:  # the Network's receive thread
            data = pdo.data
            if len(data) < size:
                return  # a short frame is not ours to decode; the staleness check sees the loss
            for j, raw in enumerate(unpack(data)):
                latest[first + j] = table[raw]
            self.rx_pdos += 1

        return on_tpdo

    def _do_close(self) -> None:
        network, node, self.network, self.node = self.network, self.node, None, None
        heartbeat, self._heartbeat = self._heartbeat, None
        self._lock = contextlib.nullcontext()
        errors: list[BaseException] = []
        steps: list[Callable[[], object]] = []
        if network is not None:
            steps.append(network.sync.stop)
        if node is not None and network is not None and network.bus is not None:
            steps.append(lambda: setattr(node.nmt, "state", self.cfg.close_state))
        if heartbeat is not None:
            steps.append(heartbeat.stop)
        if network is not None:
            steps.append(network.disconnect)
        elif self._bus is not None:
            steps.append(self._bus.shutdown)
        for step in steps:
            try:
                step()
            except Exception as exc:
                errors.append(exc)
        self._bus = None
        if errors:
            raise HalError(f"canopen: close failed: {errors[0]}") from errors[0]

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "interface": self.cfg.interface, "channel": self.cfg.channel,
                "bitrate": self.cfg.bitrate, "node_id": self.cfg.node_id, "eds": self.cfg.eds or "built-in",
                "rpdo_cob_id": hex(self.rpdo_cob_id), "tpdo_cob_ids": [hex(c) for c in self.tpdo_cob_ids],
                "sync_period_s": self.cfg.sync_period_s,
                "nmt_state": self.node.nmt.state if self.node is not None else None}

    # ---- real-time --------------------------------------------------------------------
    def _do_write(self, tick: int, mask: int) -> None:
        if mask == self._written and tick >= 0:
            return  # the module holds its outputs; a safe-state write (tick -1) always goes out
        bus = self._bus
        if bus is None:
            if tick < 0:
                return  # the safe state of a backend that never opened: nothing is driven
            raise HalError("canopen: not open")
        data = self._out.data
        for k in range(self._n_out):
            data[k] = mask >> (8 * k) & 0xFF
        self._written = -1  # unknown until the frame is queued
        with self._lock:
            bus.send(self._out, timeout=0.0)
        self._written = mask
        self.tx_rpdos += 1

    def _do_read(self, tick: int, channels: Sequence[int], out: list[int]) -> None:
        bus = self._bus
        if bus is None:
            raise HalError("canopen: not open")
        latest = self.latest
        for c in channels:
            out[c] = latest[c]
        if self.cfg.sync_period_s == 0.0:
            with self._lock:
                bus.send(self._sync, timeout=0.0)
        rx = self.rx_pdos
        if rx != self._rx_seen:
            self._rx_seen, self._quiet_reads = rx, 0
        elif self.cfg.stale_reads:
            self._quiet_reads += 1
            if self._quiet_reads >= self.cfg.stale_reads:
                raise HalError(f"canopen: no TPDO from node {self.cfg.node_id} during the last "
                               f"{self._quiet_reads} reads (module or bus lost)")

"""The slot table: which analog channels each tick of the N-tick frame samples, and from it
the tick at which each joint's PWM period begins (the seed's Figure 27).

A joint's period begins at the tick after the last channel its control law needs was
sampled, so the joints' periods are staggered through the frame.
"""

from __future__ import annotations

from dataclasses import dataclass

from config.errors import ConfigError
from config.schema import Robot3Config


@dataclass(frozen=True)
class SlotPlan:
    ticks_per_period: int
    slot_channels: tuple[tuple[int, ...], ...]  # length N; channels sampled at each slot
    joint_phase: tuple[int, ...]  # per joint: slot (tick mod N) at which its period begins
    joint_first_period: tuple[int, ...]  # per joint: absolute tick of its first full period
    joint_last_sample: tuple[int, ...]  # per joint: slot of the last channel it needs

    @property
    def samples_per_frame(self) -> int:
        return sum(len(chs) for chs in self.slot_channels)

    @property
    def max_channels_per_slot(self) -> int:
        return max((len(chs) for chs in self.slot_channels), default=0)

    def joints_starting_at(self) -> tuple[tuple[int, ...], ...]:
        """For each slot, the joints whose period begins there."""
        starting: list[list[int]] = [[] for _ in range(self.ticks_per_period)]
        for joint, phase in enumerate(self.joint_phase):
            starting[phase].append(joint)
        return tuple(tuple(js) for js in starting)


def default_channel_order(cfg: Robot3Config) -> list[int]:
    """Leg by leg: the leg's strain gages, then the pots of its joints in order; the rate gyro
    (`robot.gyro`, when enabled) last, so the joints' slots are where they are without it."""
    order: list[int] = []
    for leg in cfg.robot.legs:
        order.extend(leg.strain_channels)
        order.extend(j.pot_channel for j in cfg.robot.joints if j.leg == leg.name)
    order.extend(
        j.pot_channel for j in cfg.robot.joints if j.pot_channel not in order
    )
    if cfg.robot.gyro.enabled:
        order.append(cfg.robot.gyro.channel)
    return order


def build_slot_plan(cfg: Robot3Config, source: str = "config") -> SlotPlan:
    """Lay out (or check) the slot table and derive each joint's period phase."""
    n = cfg.llc.ticks_per_period
    slots_cfg = cfg.llc.slots
    table: list[list[int]] = [[] for _ in range(n)]
    if slots_cfg.table:
        for row in slots_cfg.table:
            tick, channels = row[0], row[1:]
            if not 0 <= tick < n:
                raise ConfigError(source, "llc.slots.table", f"tick {tick} is outside the frame 0..{n - 1}")
            if table[tick]:
                raise ConfigError(source, "llc.slots.table", f"tick {tick} appears twice")
            table[tick] = list(channels)
    else:
        order = default_channel_order(cfg)
        for i in range(0, len(order), slots_cfg.per_tick):
            tick = slots_cfg.first_tick + (i // slots_cfg.per_tick) * slots_cfg.spacing
            if tick >= n:
                raise ConfigError(source, "llc.slots", (
                    f"{len(order)} channels, {slots_cfg.per_tick} per tick every "
                    f"{slots_cfg.spacing} ticks from tick {slots_cfg.first_tick}, do not fit "
                    f"in a frame of {n} ticks (tick_hz/pwm_hz)"
                ))
            table[tick] = order[i : i + slots_cfg.per_tick]

    sample_slot: dict[int, int] = {}
    for tick, sampled in enumerate(table):
        for ch in sampled:
            if not 0 <= ch < cfg.robot.adc.channels:
                raise ConfigError(source, "llc.slots.table", f"channel {ch} does not exist")
            if ch in sample_slot:
                raise ConfigError(source, "llc.slots.table", f"channel {ch} is sampled twice per frame")
            sample_slot[ch] = tick

    gyro = cfg.robot.gyro
    if gyro.enabled and gyro.channel not in sample_slot:
        raise ConfigError(source, "llc.slots.table", f"the gyro's channel {gyro.channel} is never sampled")
    phases: list[int] = []
    firsts: list[int] = []
    lasts: list[int] = []
    for index, joint in enumerate(cfg.robot.joints):
        needed = cfg.robot.joint_channels(index)
        missing = [ch for ch in needed if ch not in sample_slot]
        if missing:
            raise ConfigError(source, "llc.slots", (
                f"joint {joint.name} needs channel(s) {missing} that the slot table never samples"
            ))
        last = max(sample_slot[ch] for ch in needed)
        lasts.append(last)
        phases.append((last + 1) % n)
        firsts.append(last + 1)  # frame 0: the first tick at which all its samples are fresh
    return SlotPlan(
        ticks_per_period=n,
        slot_channels=tuple(tuple(chs) for chs in table),
        joint_phase=tuple(phases),
        joint_first_period=tuple(firsts),
        joint_last_sample=tuple(lasts),
    )


def sampled_groups(cfg: Robot3Config) -> tuple[tuple[int, ...], ...]:
    """The channel groups the scheduler samples together, one per tick of the slot table (every
    channel at once under the `continuous` scheme): what an ADC backend prepares at open."""
    if cfg.llc.pulse_scheme == "continuous":  # every channel every tick (llc.scheduler)
        return (tuple(range(cfg.robot.adc.channels)),)
    return tuple(tuple(g) for g in build_slot_plan(cfg).slot_channels)

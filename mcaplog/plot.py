"""`robot3 log plot`: PNG figures of a run for a person (matplotlib, Agg backend).

Panels, stacked on one time axis (seconds from the run's first message):
- one per requested joint: the LLC's measured angle (`/llc/joints`) and, when the run was
  simulated, the plant's true angle (`/sim/joints`), in degrees;
- the valve raster: each requested valve's commanded state per tick from `/llc/ticks`, one row
  per valve (a bar where energized);
- named numeric fields of any topic (`name`, `name[3]`, `a.b` for JSON), with their units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcaplog.errors import LogError, SchemaError
from mcaplog.reader import iter_run
from mcaplog.runs import (
    NS,
    ConfigSource,
    RequestError,
    field_unit,
    field_value,
    joint_names,
    metadata_of,
    valve_owners,
    window,
)
from mcaplog.topics import BY_NAME, decode

LLC_JOINTS, SIM_JOINTS, TICKS = "/llc/joints", "/sim/joints", "/llc/ticks"


@dataclass
class PlotRequest:
    joints: list[str] = field(default_factory=list)  # names, or ["all"]
    valves: list[int] = field(default_factory=list)
    topic: str | None = None
    fields: list[str] = field(default_factory=list)
    start_s: float | None = None
    end_s: float | None = None
    config: ConfigSource | None = None  # joint names when the run did not record its config


@dataclass
class _Series:
    t: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)


def parse_valves(text: str) -> list[int]:
    """`0-5,12` -> [0, 1, 2, 3, 4, 5, 12]."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                lo, hi = (int(p) for p in part.split("-", 1))
                out.extend(range(lo, hi + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise RequestError(f"bad valve list {text!r}: use e.g. 0-5,12") from None
    if not out or any(not 0 <= v < 64 for v in out):
        raise RequestError(f"bad valve list {text!r}: valves are 0..63")
    return sorted(set(out))


def plot(path: str | Path, out: str | Path, req: PlotRequest) -> dict[str, Any]:
    if not (req.joints or req.valves or req.topic):
        raise RequestError("nothing to plot: give --joints, --valves or --topic with --fields")
    if req.topic is not None:
        if req.topic not in BY_NAME:
            raise RequestError(f"unknown topic {req.topic!r}")
        if not req.fields:
            raise RequestError("--topic needs --fields")
    metadata = metadata_of(path)
    names = joint_names(metadata, req.config) if req.joints else []
    owners = valve_owners(metadata, req.config) if req.valves else {}
    wanted = names if req.joints == ["all"] else req.joints
    unknown = [j for j in wanted if j not in names]
    if unknown:
        raise RequestError(f"unknown joint(s) {', '.join(unknown)}; the run's joints: {', '.join(names)}")
    index = {j: names.index(j) for j in wanted}

    topics = set()
    if wanted:
        topics |= {LLC_JOINTS, SIM_JOINTS}
    if req.valves:
        topics.add(TICKS)
    if req.topic:
        topics.add(req.topic)
    t0, start_ns, end_ns = window(path, req.start_s, req.end_s)
    measured = {j: _Series() for j in wanted}
    truth = {j: _Series() for j in wanted}
    fields = {f: _Series() for f in req.fields}
    tick_times: list[float] = []
    tick_numbers: list[int] = []
    masks: list[int] = []
    tick0: tuple[float, int] | None = None
    for m in iter_run(path, topics=sorted(topics), start_ns=start_ns, end_ns=end_ns):
        try:
            d = decode(BY_NAME[m.topic], m.data)
        except SchemaError:
            continue
        t = (m.log_time_ns - t0) / NS
        if m.topic == req.topic:
            for spec, series in fields.items():
                try:
                    value = field_value(d, spec)
                except KeyError:
                    continue
                if isinstance(value, (int, float)):
                    series.t.append(t)
                    series.y.append(float(value))
        if m.topic in (LLC_JOINTS, SIM_JOINTS):
            target = measured if m.topic == LLC_JOINTS else truth
            angles = d["angle"]
            for j, i in index.items():
                if i < len(angles):
                    target[j].t.append(t)
                    target[j].y.append(math.degrees(angles[i]))
        elif m.topic == TICKS:
            # tick times from the tick count, anchored at the first frame, so the raster keeps the
            # scheduler's own spacing rather than the jitter of when frames reached the log
            if tick0 is None:
                tick0 = (t, int(d["first_tick"]))
            hz = int(d["tick_hz"]) or 1
            for k, mask in enumerate(d["valve_mask"]):
                tick_numbers.append(int(d["first_tick"]) + k)
                tick_times.append(tick0[0] + (int(d["first_tick"]) + k - tick0[1]) / hz)
                masks.append(int(mask))
    missing = [f"{LLC_JOINTS} for {j}" for j in wanted if not measured[j].t]
    if req.valves and not masks:
        missing.append(f"{TICKS} (valve masks)")
    missing += [f"{req.topic} field {f} (numeric)" for f, s in fields.items() if not s.t]
    if missing:
        raise LogError(f"no data in the window for: {'; '.join(missing)}")
    panels = _draw(Path(out), path, wanted, measured, truth, req, fields, (tick_numbers, tick_times, masks),
                   owners)
    points = (sum(len(s.t) for s in measured.values()) + sum(len(s.t) for s in truth.values())
              + sum(len(s.t) for s in fields.values()) + len(masks))
    return {"out": str(out), "bytes": Path(out).stat().st_size, "panels": panels, "points": points,
            "t0_ns": t0}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw(out: Path, path: str | Path, joints: list[str], measured: dict[str, _Series],
          truth: dict[str, _Series], req: PlotRequest, fields: dict[str, _Series],
          ticks: tuple[list[int], list[float], list[int]], owners: dict[int, str]) -> list[str]:
    import numpy as np

    plt = _pyplot()
    heights = [2.2] * len(joints) + ([max(2.0, 0.28 * len(req.valves) + 1.0)] if req.valves else [])
    heights += [3.0] if req.topic else []
    figure, axes = plt.subplots(len(heights), 1, figsize=(11, sum(heights) + 0.8), sharex=True,
                                gridspec_kw={"height_ratios": heights}, squeeze=False)
    axes = list(axes[:, 0])
    panels: list[str] = []
    for j in joints:
        ax = axes.pop(0)
        ax.plot(measured[j].t, measured[j].y, lw=1.2, label="measured (/llc/joints)")
        if truth[j].t:
            ax.plot(truth[j].t, truth[j].y, lw=1.0, ls="--", label="ground truth (/sim/joints)")
        ax.set_ylabel("angle (deg)")
        ax.set_title(f"joint {j}", fontsize=10, loc="left")
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize=8, loc="upper right")
        panels.append(f"joint {j}")
    if req.valves:
        ax = axes.pop(0)
        numbers = np.asarray(ticks[0], dtype=np.int64)
        times = np.asarray(ticks[1])
        all_masks = np.asarray(ticks[2], dtype=np.uint64)
        # ticks missing from the log are left blank, not bridged by the state before them
        cuts = np.flatnonzero(np.diff(numbers) != 1) + 1
        for seg in np.split(np.arange(len(numbers)), cuts):
            t, m = times[seg], all_masks[seg]
            for row, v in enumerate(req.valves):
                bits = ((m >> np.uint64(v)) & np.uint64(1)).astype(np.int8)
                # only the edges: a run of 8 kHz ticks would otherwise be millions of vertices
                keep = np.flatnonzero(np.diff(bits, prepend=-1, append=-1) != 0)
                keep = keep[keep < len(bits)]
                tt = np.append(t[keep], t[-1])
                bb = np.append(bits[keep], bits[-1])
                ax.fill_between(tt, row, row + 0.8 * bb, step="post", color=f"C{v % 10}", lw=0)
        labels = [f"valve {v} ({owners[v]})" if v in owners else f"valve {v}" for v in req.valves]
        ax.set_yticks([r + 0.4 for r in range(len(req.valves))], labels,
                      fontsize=7 if len(req.valves) > 16 else 9)
        ax.set_ylim(-0.2, len(req.valves))
        ax.set_title("commanded valve state per tick (/llc/ticks; bar = energized)", fontsize=10, loc="left")
        ax.grid(True, axis="x", alpha=0.4)
        panels.append("valves " + ",".join(map(str, req.valves)))
    if req.topic:
        ax = axes.pop(0)
        topic = BY_NAME[req.topic]
        units = set()
        for spec, series in fields.items():
            unit = field_unit(topic, spec)
            units.add(unit)
            ax.plot(series.t, series.y, lw=1.2, marker="." if len(series.t) < 200 else None,
                    label=f"{spec} ({unit})" if unit else spec)
        unit_text = ", ".join(sorted(u for u in units if u)) or "value"
        ax.set_ylabel(unit_text)
        ax.set_title(f"{req.topic}", fontsize=10, loc="left")
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize=8, loc="upper right")
        panels.append(f"{req.topic}: {', '.join(fields)}")
    figure.axes[-1].set_xlabel("time since the run's first message (s)")
    figure.suptitle(f"robot3 log: {Path(path).name}", fontsize=12)
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=110)
    plt.close(figure)
    return panels

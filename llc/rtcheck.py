"""`robot3 llc --check-rt`: how ready this machine is to run the 8 kHz tick (like LinuxCNC's
latency checks, but read off the kernel's files rather than measured; `robot3 latency-test`
measures).

Each check reads /proc, /sys or a resource limit and says ok (True), not (False) or not
applicable (None), with the value it read and, when not ok, what to change:

- preemption: PREEMPT_RT (/sys/kernel/realtime = 1, or "PREEMPT_RT" in the kernel version) is
  best; full preemption (PREEMPT, or PREEMPT_DYNAMIC booted preempt=full) will do; voluntary or
  none delays a woken tick behind kernel work.
- isolated CPU: `[realtime] cpu` in /sys/devices/system/cpu/isolated (isolcpus=), so nothing
  else is scheduled there; nohz_full (its timer tick off) reported beside it.
- SMT sibling: the tick CPU's hyper-thread sibling shares its core: should be isolated too
  (or SMT off).
- governor: `performance` on the tick CPU (a frequency change stalls it); None without cpufreq
  (a VM, or a fixed clock).
- idle states: the deepest enabled cpuidle state's exit latency on the tick CPU (tens of us
  are a missed tick; disable states or boot with idle=poll / processor.max_cstate=1).
- clocksource: `tsc` (hpet or acpi_pm make every clock read microseconds).
- SCHED_FIFO: CAP_SYS_NICE, or RLIMIT_RTPRIO at least `[realtime] fifo_priority`.
- memory lock: CAP_IPC_LOCK or an unlimited RLIMIT_MEMLOCK, for `--mlock`.
- RT throttling: kernel.sched_rt_runtime_us of sched_rt_period_us. The default 950000 of
  1000000 takes the CPU away from SCHED_FIFO tasks for 50 ms of each second once they have used
  the rest: harmless while the tick sleeps between deadlines (it busy-waits only the last
  `[realtime] spin_s`), so this is ok when spin_s x tick_hz stays under the allowed share, and
  -1 (no throttling) is reported as a risk: a runaway FIFO task then owns its CPU.

Pure apart from `SystemReader`, which the tests replace with a dict of files.
"""

from __future__ import annotations

import os
import resource
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from config.schema import Robot3Config

CAP_IPC_LOCK = 14
CAP_SYS_NICE = 23
IDLE_LATENCY_OK_US = 10  # an idle state whose exit takes longer than this costs ticks


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool | None  # None: not applicable here
    value: str
    advice: str = ""

    def as_json(self) -> dict[str, Any]:
        return {"check": self.name, "ok": self.ok, "value": self.value,
                **({"advice": self.advice} if self.advice else {})}


@dataclass
class SystemReader:
    """What the checks read; replaced in tests."""

    read: Callable[[str], str | None]  # a file's text (stripped), None if absent/unreadable
    glob: Callable[[str], list[str]]
    rlimit: Callable[[int], tuple[int, int]]
    kernel_version: str
    cpu_count: int
    affinity: frozenset[int]

    @classmethod
    def live(cls) -> SystemReader:
        def read(path: str) -> str | None:
            try:
                return Path(path).read_text().strip()
            except OSError:
                return None

        def glob(pattern: str) -> list[str]:
            import glob as g
            return sorted(g.glob(pattern))

        return cls(read, glob, resource.getrlimit, os.uname().version, os.cpu_count() or 1,
                   frozenset(os.sched_getaffinity(0)))


def parse_cpu_list(text: str | None) -> set[int]:
    """'0-2,5' -> {0, 1, 2, 5}; '' or None -> set()."""
    out: set[int] = set()
    for part in (text or "").split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            lo, hi = part.split("-", 1)
            out.update(range(int(lo), int(hi) + 1))
        else:
            out.add(int(part))
    return out


def _capabilities(status: str | None) -> int:
    for line in (status or "").splitlines():
        if line.startswith("CapEff:"):
            return int(line.split()[1], 16)
    return 0


def check_machine(cfg: Robot3Config, sys: SystemReader | None = None) -> list[Check]:
    sys = sys or SystemReader.live()
    rt = cfg.realtime
    cpu = rt.cpu
    checks: list[Check] = []
    # preemption model
    version = sys.kernel_version
    if sys.read("/sys/kernel/realtime") == "1" or "PREEMPT_RT" in version:
        checks.append(Check("preemption", True, "PREEMPT_RT"))
    else:
        dynamic = sys.read("/sys/kernel/debug/sched/preempt")
        if dynamic is not None and "(full)" in dynamic:
            checks.append(Check("preemption", True, f"PREEMPT_DYNAMIC, {dynamic}"))
        elif "PREEMPT " in version + " " and "PREEMPT_DYNAMIC" not in version:
            checks.append(Check("preemption", True, "PREEMPT (full)"))
        else:
            model = ("PREEMPT_DYNAMIC" + (f", {dynamic}" if dynamic else " (mode unreadable: debugfs)")
                     if "PREEMPT_DYNAMIC" in version else "voluntary or none")
            checks.append(Check("preemption", False, model,
                                "a PREEMPT_RT kernel (Debian: linux-image-rt-amd64 / -rt-arm64), or boot "
                                "a PREEMPT_DYNAMIC kernel with preempt=full"))
    # the tick CPU
    if cpu < 0:
        checks.append(Check("tick cpu", False, "unpinned ([realtime] cpu = -1)",
                            "pin the tick: set [realtime] cpu to an isolated CPU"))
    elif cpu >= sys.cpu_count or cpu not in sys.affinity:
        checks.append(Check("tick cpu", False, f"cpu {cpu} of {sys.cpu_count}, "
                            f"allowed {sorted(sys.affinity)}",
                            "set [realtime] cpu to a CPU this process may use"))
    else:
        checks.append(Check("tick cpu", True, f"cpu {cpu}"))
        base = f"/sys/devices/system/cpu/cpu{cpu}"
        isolated = parse_cpu_list(sys.read("/sys/devices/system/cpu/isolated"))
        nohz = parse_cpu_list(sys.read("/sys/devices/system/cpu/nohz_full"))
        checks.append(Check("isolated cpu", cpu in isolated,
                            f"isolated {sorted(isolated) or 'none'}, nohz_full {sorted(nohz) or 'none'}",
                            "" if cpu in isolated else
                            f"boot with isolcpus={cpu} nohz_full={cpu} rcu_nocbs={cpu}"))
        siblings = parse_cpu_list(sys.read(f"{base}/topology/thread_siblings_list")) - {cpu}
        if siblings:
            ok = siblings <= isolated
            checks.append(Check("smt sibling", ok, f"cpu {cpu} shares its core with {sorted(siblings)}",
                                "" if ok else "isolate the sibling too, or turn SMT off"))
        else:
            checks.append(Check("smt sibling", True, "none"))
        governor = sys.read(f"{base}/cpufreq/scaling_governor")
        if governor is None:
            checks.append(Check("governor", None, "no cpufreq (a VM or a fixed clock)"))
        else:
            checks.append(Check("governor", governor == "performance", governor,
                                "" if governor == "performance" else
                                f"echo performance > {base}/cpufreq/scaling_governor"))
        worst = None
        for state in sys.glob(f"{base}/cpuidle/state*"):
            if sys.read(f"{state}/disable") == "1":
                continue
            latency = sys.read(f"{state}/latency")
            if latency is not None and latency.isdigit():
                us = int(latency)
                if worst is None or us > worst[0]:
                    worst = (us, sys.read(f"{state}/name") or Path(state).name)
        if worst is None:
            checks.append(Check("idle states", None, "no cpuidle states"))
        else:
            ok = worst[0] <= IDLE_LATENCY_OK_US
            checks.append(Check("idle states", ok,
                                f"deepest enabled {worst[1]}: {worst[0]} us exit latency",
                                "" if ok else "disable the deep states (cpupower idle-set -D 10) or boot "
                                "with processor.max_cstate=1"))
    source = sys.read("/sys/devices/system/clocksource/clocksource0/current_clocksource")
    if source is None:
        checks.append(Check("clocksource", None, "unreadable"))
    else:
        checks.append(Check("clocksource", source == "tsc", source,
                            "" if source == "tsc" else "a machine with a stable TSC (clocksource=tsc)"))
    caps = _capabilities(sys.read("/proc/self/status"))
    rtprio = sys.rlimit(resource.RLIMIT_RTPRIO)[0]
    fifo_ok = bool(caps >> CAP_SYS_NICE & 1) or rtprio == resource.RLIM_INFINITY or rtprio >= rt.fifo_priority
    checks.append(Check("sched_fifo", fifo_ok,
                        f"CAP_SYS_NICE {'yes' if caps >> CAP_SYS_NICE & 1 else 'no'}, RLIMIT_RTPRIO "
                        f"{'unlimited' if rtprio == resource.RLIM_INFINITY else rtprio} "
                        f"(wanted {rt.fifo_priority})",
                        "" if fifo_ok else "LimitRTPRIO= / AmbientCapabilities=CAP_SYS_NICE in the unit "
                        "(deploy/systemd/), or an rtprio line in /etc/security/limits.conf"))
    memlock = sys.rlimit(resource.RLIMIT_MEMLOCK)[0]
    lock_ok = bool(caps >> CAP_IPC_LOCK & 1) or memlock == resource.RLIM_INFINITY
    checks.append(Check("memory lock", lock_ok,
                        f"CAP_IPC_LOCK {'yes' if caps >> CAP_IPC_LOCK & 1 else 'no'}, RLIMIT_MEMLOCK "
                        f"{'unlimited' if memlock == resource.RLIM_INFINITY else memlock}",
                        "" if lock_ok else "LimitMEMLOCK=infinity in the unit, for --mlock"))
    runtime = sys.read("/proc/sys/kernel/sched_rt_runtime_us")
    period = sys.read("/proc/sys/kernel/sched_rt_period_us")
    if runtime is None or period is None:
        checks.append(Check("rt throttling", None, "unreadable"))
    elif int(runtime) < 0:
        checks.append(Check("rt throttling", True, "off (sched_rt_runtime_us = -1)",
                            "a runaway SCHED_FIFO task now owns its CPU: keep the tick's CPU isolated"))
    else:
        share = int(runtime) / int(period)
        spin = rt.spin_s * cfg.llc.tick_hz
        ok = spin < share
        checks.append(Check("rt throttling", ok, f"{runtime} of {period} us; the tick busy-waits "
                                                 f"{100 * min(spin, 1.0):.0f} % of its CPU",
                            "" if ok else "shorten [realtime] spin_s, or set kernel.sched_rt_runtime_us = -1 "
                            "on an isolated tick CPU"))
    return checks


def report(checks: list[Check]) -> dict[str, Any]:
    failed = [c.name for c in checks if c.ok is False]
    return {"ready": not failed, "not_ready": failed, "checks": [c.as_json() for c in checks]}


def format_report(rep: Mapping[str, Any]) -> str:
    mark = {True: "ok  ", False: "NOT ", None: "n/a "}
    verdict = "ready" if rep["ready"] else "not ready: " + ", ".join(rep["not_ready"])
    lines = [f"robot3 llc --check-rt: {verdict}"]
    for c in rep["checks"]:
        lines.append(f"  {mark[c['ok']]} {c['check']:<14} {c['value']}")
        if c.get("advice"):
            lines.append(f"       -> {c['advice']}")
    return "\n".join(lines)

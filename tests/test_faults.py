"""Faults the daemons survive, staged by `tools.bench_faults` (the functions behind
`robot3 bench faults`, which prints the figures) and judged from the LLC's own log: every valve
goes safe after the last good command, and a session drives the valves again afterwards,
without restarting the LLC (and, for a cut link, without restarting the HLC either).

These run real processes on the wall clock, so they must hold on a loaded 2-CPU machine: the
staging waits for conditions (a session that has held) with generous deadlines, and the time to
safe is held to SAFE_BOUND_MS, not to the 50 ms target, which the bench reports (37-40 ms on
this machine unloaded)."""

from __future__ import annotations

from pathlib import Path

from tests.marks import WALL_CLOCK_DAEMONS
from tools.bench_faults import kill9_hlc, link_cut, noisy_line, serial_cut

# The watchdog's 4 PWM periods (50 ms) run on the LLC's tick clock; on a loaded machine the
# ticks run late (seen here: 2-14 ms, 3-38 % of ticks late with both CPUs busy) and the log's
# tick times with them. Five times the target is what such a machine meets with room; a
# watchdog that did not fire at all would leave the valves driven for the whole silence
# (CUT_S or HLC_ABSENT_S, 0.5 s, or more) and fail it.
SAFE_BOUND_MS = 250.0


@WALL_CLOCK_DAEMONS
def test_kill_9_of_the_hlc_makes_the_llc_safe_and_a_new_hlc_takes_over(tmp_path: Path) -> None:
    f = kill9_hlc(tmp_path)
    print(f"kill -9 of the HLC: every valve safe {f['safe_ms']:.1f} ms after the last good command")
    assert f["safe_ms"] is not None and f["safe_ms"] <= SAFE_BOUND_MS, f
    # one LLC, two HLCs (two connections); on a loaded machine a late HLC period can also trip
    # the watchdog within a session (each a new handshake), which is the watchdog doing its job
    assert f["llc_connections"] == 2 and f["llc_handshakes"] >= 2 and f["watchdog_trips"] >= 1
    assert f["new_hlc_handshakes"] >= 1 and f["driven_again"] and f["valves_safe_at_end"]


@WALL_CLOCK_DAEMONS
def test_a_cut_link_makes_the_llc_safe_and_both_daemons_resume_when_it_is_restored(tmp_path: Path) -> None:
    f = link_cut(tmp_path)
    print(f"link cut: every valve safe {f['safe_ms']:.1f} ms after the last good command")
    assert f["safe_ms"] is not None and f["safe_ms"] <= SAFE_BOUND_MS, f
    assert f["both_running_after"] and f["relay_connections"] >= 2 and f["llc_connections"] >= 2
    assert f["hlc_connects"] >= 2 and f["hlc_handshakes"] >= 2  # the same HLC, a new session
    assert f["driven_again"] and f["valves_safe_at_end"]


def test_the_posture_loop_over_a_noisy_line_never_trips_the_watchdog_nor_loses_a_tick(tmp_path: Path) -> None:
    """A short, harsher version of the issue's 10-minute load figure (README): 12 s of the stand
    scenario's posture loop over the emulated 115200 bps line with one byte in a thousand
    corrupted. Frames are lost and counted; the watchdog never fires; the log has every tick."""
    f = noisy_line(tmp_path, 12.0, 1e-3)
    assert f["bytes_corrupted"] > 100 and f["frames_rejected"] > 10
    assert f["watchdog_trips"] == 0 and f["hlc_link_lost"] == 0 and f["transactions_failed"] == 0
    assert f["stood"]  # it still stood up and held
    assert f["log_ok"] and f["log_gaps"] == 0 and f["log_ticks"] == 12 * 8000


@WALL_CLOCK_DAEMONS
def test_a_cut_serial_line_makes_the_llc_safe_and_both_resume(tmp_path: Path) -> None:
    f = serial_cut(tmp_path)
    print(f"serial line cut: every valve safe {f['safe_ms']:.1f} ms after the last good command")
    assert f["safe_ms"] is not None and f["safe_ms"] <= SAFE_BOUND_MS, f
    assert f["both_running_after"] and f["hlc_handshakes"] >= 2 and f["llc_handshakes"] >= 2
    assert f["driven_again"] and f["valves_safe_at_end"]

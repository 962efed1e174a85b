"""The `robot3` command line: exit codes, one-line errors, JSON output, the sim shell."""

from __future__ import annotations

import json
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from tools.cli import COMMANDS, main

REPO = Path(__file__).resolve().parents[1]


def _json(capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, out  # exactly one JSON object
    result = json.loads(out[0])
    assert isinstance(result, dict)
    return result


def test_config_error_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sim", "--speed", "max", "--set", "llc.tick_hz=8001"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "llc" in err[0] and "not a multiple" in err[0]
    assert "Traceback" not in err[0]


def test_unknown_override_key_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sim", "--set", "llc.nope=1"]) == 2
    assert "llc.nope" in capsys.readouterr().err



def test_sim_runs_lockstep_and_ends_with_valves_safe(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sim", "--speed", "max", "--duration", "0.5", "--hal", "null", "--json",
                 "--scenario", "valve-sweep"])
    assert code == 0
    s = _json(capsys)
    assert s["ticks"] == 4000 and s["frames"] == 40 and s["samples"] == 40 * 42
    assert s["valves_safe_at_end"] is True and s["frames_dropped"] == 0
    assert isinstance(s["valve_edges"], int) and s["valve_edges"] > 40 * 48


def test_sim_is_deterministic(capsys: pytest.CaptureFixture[str]) -> None:
    keys = ("ticks", "valve_edges", "mean_energized_valves", "law_runs")
    runs = []
    for _ in range(2):
        assert main(["sim", "--speed", "max", "--duration", "0.3", "--hal", "null", "--json",
                     "--scenario", "valve-sweep", "--set", "llc.pulse_scheme=pfm"]) == 0
        s = _json(capsys)
        runs.append(tuple(s[k] for k in keys))
    assert runs[0] == runs[1]


def _duty_csv(rows: list[tuple[int, list[int]]]) -> str:
    header = "period," + ",".join(f"valve_{i}" for i in range(48))
    return "\n".join([header, *(f"{p}," + ",".join(map(str, d)) for p, d in rows)]) + "\n"


def test_open_loop_duty_file_drives_the_valves(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "duty.csv"
    path.write_text(_duty_csv([(0, [100] * 48), (10, [0] * 48)]))
    assert main(["sim", "--speed", "max", "--duration", "0.5", "--hal", "null", "--json",
                 "--scenario", "open-loop", "--duty-file", str(path)]) == 0
    s = _json(capsys)
    # every valve on for its periods 0..9, then off: one rising and one falling edge each
    assert s["valve_edges"] == 2 * 48


@pytest.mark.parametrize(
    ("rows", "fragment"),
    [
        ([(0, [101] * 48)], "valve_0: duty 101"),
        ([(3, [1] * 48), (2, [1] * 48)], "does not follow"),
        ([(0, [1] * 47)], "columns"),
    ],
)
def test_bad_duty_files_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                    rows: list[tuple[int, list[int]]], fragment: str) -> None:
    path = tmp_path / "duty.csv"
    path.write_text(_duty_csv(rows))
    assert main(["sim", "--speed", "max", "--hal", "null", "--scenario", "open-loop",
                 "--duty-file", str(path)]) == 2
    err = capsys.readouterr().err
    assert fragment in err and "duty.csv:" in err


def test_continuous_is_refused_where_the_hal_cannot_sample_every_channel(
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import replace

    from hal.null import NullHal

    caps = NullHal().capabilities
    monkeypatch.setattr(NullHal, "capabilities",
                        property(lambda self: replace(caps, samples_all_channels_each_tick=False)))
    assert main(["sim", "--speed", "max", "--hal", "null", "--duration", "0.1",
                 "--set", "llc.pulse_scheme=continuous"]) == 2
    assert "continuous" in capsys.readouterr().err


def test_bench_sim_json_has_the_contract_key(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sim", "--seconds", "0.1", "--repeats", "1", "--json"]) == 0
    figures = _json(capsys)
    # the pinned figure is the median of the repeats, each simulated seconds per wall second, of
    # the main job's workload, which the JSON names
    assert figures["realtime_factor"] == statistics.median(figures["realtime_factors"])
    assert figures["workload"] == "walk" and figures["seconds_per_run"] == 0.1
    assert figures["hal"] == "sim" and figures["ik_runtime"] == "tracker" and figures["logging"]
    assert figures["sweep_realtime_factor"] > 0 and figures["realtime_factor_without_log"] > 0
    # where the simulated millisecond went: every part timed, the buckets exclusive (the raw
    # buckets and what was left add up to the instrumented run's wall time; less the stopwatch's
    # own cost, to that run's wall time less that cost), no bucket raised by the correction
    parts = figures["us_per_sim_ms_by_part"]
    assert {"plant", "llc", "hlc", "log"} <= set(parts) and all(parts[p] > 0 for p in ("plant", "llc", "hlc"))
    raw, corrected = figures["us_per_sim_ms_uncorrected"], figures["us_per_sim_ms"]
    assert sum(raw.values()) == pytest.approx(1e3 / figures["instrumented_realtime_factor"], rel=0.05)
    assert sum(parts.values()) == pytest.approx(1e3 / figures["breakdown_realtime_factor"], rel=0.05)
    assert set(raw) == set(corrected) and all(corrected[k] <= raw[k] for k in raw)
    cost = figures["stopwatch_us_per_call"]
    assert cost["calls"] > 0 and cost["inside"] > 0 and cost["outside"] > 0


def test_console_script_is_installed() -> None:
    exe = shutil.which("robot3")
    assert exe is not None, "pip install -e . provides the robot3 console script"
    done = subprocess.run([exe, "sim", "--set", "llc.pwm_hz=7"], capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "pwm_hz" in done.stderr


def test_a_command_imports_its_own_module_only() -> None:
    """`robot3 log ...` (or `robot3 llc`, on the robot) does not load the simulator, MuJoCo or
    the other commands: every daemon spawned paid about a second of start-up for them."""
    code = ("import sys; from tools import cli; cli.build_parser(only=cli._command_in(['log', 'info', 'x']));"
            "print(sorted(m for m in sys.modules if m.startswith('tools.') and m.endswith('_cmd')));"
            "print('mujoco' in sys.modules); print('dask' in sys.modules or 'distributed' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          check=True, cwd=REPO)
    loaded, mujoco, dask = done.stdout.splitlines()
    assert loaded == "['tools.bench_cmd', 'tools.log_cmd']" and mujoco == "False"  # bench: its help text
    assert dask == "False"
    all_of_them = code.replace("only=cli._command_in(['log', 'info', 'x'])", "")
    everything = subprocess.run([sys.executable, "-c", all_of_them], capture_output=True, text=True,
                                timeout=60, check=True, cwd=REPO)
    assert everything.stdout.count("_cmd") == len(COMMANDS)  # without `only`: every command
    assert everything.stdout.splitlines()[-1] == "False"  # Dask only when `robot3 sweep` runs


def test_the_bench_commands_help_names_every_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.bench_cmd import BENCHES

    with pytest.raises(SystemExit):
        main(["--help"])
    listing = " ".join(capsys.readouterr().out.split())  # argparse wraps the line
    line = listing[listing.index("bench benchmarks ("):]
    line = line[:line.index(")") + 1]
    assert all(name in line for name in [*BENCHES, "all"]), line

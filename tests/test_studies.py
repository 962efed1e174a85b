"""`robot3 study`: the seed's section 6.2 studies from the models (sim_backend/studies.py)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from config import Robot3Config, load_config
from sim_backend import studies
from tools.cli import main

CONTRACT_SCHEMES = {"simple_50", "simple_100", "continuous_50", "predicted_50", "pfm_10ms", "pfm_5ms"}


@pytest.fixture(scope="module")
def cfg() -> Robot3Config:
    return load_config()


def _json(capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, out
    result = json.loads(out[0])
    assert isinstance(result, dict)
    return result


# ---- valve-timing ---------------------------------------------------------------------------
def test_valve_timing_figure_31_numbers(cfg: Robot3Config) -> None:
    result = studies.valve_timing(cfg)
    assert result["pwm_hz"] == 80
    points = {p["duty"]: p for p in result["points"]}
    assert sorted(points) == list(range(1, 101))
    assert points[50]["open"] == pytest.approx(0.32, abs=0.01)
    assert points[50]["close"] == pytest.approx(0.57, abs=0.01)
    for d in range(1, 32):  # shorter than the 4 ms open delay: never opens
        assert points[d]["open"] is None and points[d]["close"] is None
    for d in (98, 99, 100):  # stays open
        assert points[d]["close"] is None
    for d in range(32, 93):  # cold opening at 4 ms, closing about 1 ms after de-energize
        assert points[d]["open"] == pytest.approx(0.32, abs=1e-6)
        assert d / 100 < points[d]["close"] <= d / 100 + 0.08 + 1e-9
    opens = [points[d]["open"] for d in range(92, 98)]
    assert all(a > b for a, b in itertools.pairwise(opens))  # earlier above 92 %
    closes = [points[d]["close"] for d in range(32, 98)]
    assert all(a < b or b == a == 1.0 for a, b in itertools.pairwise(closes))
    assert points[93]["close"] == 1.0  # shut by the next energize command (current < threshold)


# ---- valve-curve ----------------------------------------------------------------------------
def test_valve_curve_zero_force_and_monotonic(cfg: Robot3Config) -> None:
    eps = 1e-3
    result = studies.valve_curve(cfg, pwm_hz=50, duties=range(0, 101, 3), epsilon=eps)
    assert result["pwm_hz"] == 50
    forces = [p["force"] for p in result["points"]]
    duties = [p["duty"] for p in result["points"]]
    assert all(0.0 <= f <= 1.0 for f in forces)
    assert all(a <= b + 1e-9 for a, b in itertools.pairwise(forces))
    first = next(i for i, f in enumerate(forces) if f > eps)
    assert result["zero_force_duty"] == duties[first - 1]
    assert all(f <= eps for f in forces[:first])
    # the 4 ms open delay is 20 % of a 20 ms period: no force below it
    assert 15 <= result["zero_force_duty"] < 20
    assert forces[-1] == pytest.approx(1.0)
    assert result["sigmoid"] is not None and result["sigmoid"]["rms"] < 0.05


def test_valve_curve_full_grid_onset(cfg: Robot3Config) -> None:
    result = studies.valve_curve(cfg, duties=range(15, 26))
    assert result["zero_force_duty"] == 19
    assert {"pwm_hz", "zero_force_duty", "points"} <= set(result)


@pytest.mark.parametrize("true", [(1.03, 4.3, 0.1, 0.13), (1.2, 3.0, 0.08, 0.2), (0.9, 6.0, 0.15, 0.05)])
def test_sigmoid_fit_recovers_parameters(true: tuple[float, float, float, float]) -> None:
    d = np.arange(0.0, 101.0, 2.0)
    rng = np.random.default_rng(1)
    y = studies.sigmoid(d, *true) + rng.normal(0.0, 1e-4, d.size)
    fit = studies.fit_sigmoid(d, y, start=(1.0, 4.0, 0.12, 0.1))
    got = (fit["a"], fit["b"], fit["c"], fit["e"])
    assert got == pytest.approx(true, rel=0.03, abs=0.005)
    assert fit["rms"] < 3e-4


def test_seed_sigmoid_crosses_zero_near_23_percent() -> None:
    assert studies.sigmoid_zero(studies.SEED_SIGMOID) == pytest.approx(23.6, abs=0.1)


def test_inverse_curve_round_trip(cfg: Robot3Config) -> None:
    curve = studies.scheme_valve_curve(cfg, "simple", 50, duties=range(0, 101, 5))
    inverse = studies.InverseCurve.from_curve(curve)
    forces = dict(curve)
    for d in (30, 50, 70):
        assert inverse.duty(forces[d]) == pytest.approx(d, abs=0.1)
    assert inverse.duty(0.0) <= 20.0


def test_scheme_valve_curves_steady_state(cfg: Robot3Config) -> None:
    simple = dict(studies.scheme_valve_curve(cfg, "simple", 50, duties=(10, 50, 90)))
    continuous = dict(studies.scheme_valve_curve(cfg, "continuous", 50, duties=(10, 50, 90)))
    predicted = dict(studies.scheme_valve_curve(cfg, "predicted", 50, duties=(10, 50, 90)))
    assert continuous == pytest.approx(simple)  # a constant input: the same train
    assert predicted[50] == pytest.approx(simple[50])  # shifted only
    assert simple[10] == 0.0 and predicted[10] > 0.0  # energized for the pretension only
    pfm = dict(studies.scheme_valve_curve(cfg, "pfm", 100, 0.005, duties=(0, 50, 100)))
    assert pfm[0] == 0.0 and 0.0 < pfm[50] < 1.0 and pfm[100] == pytest.approx(1.0)


# ---- pulse-schemes --------------------------------------------------------------------------
def test_pulse_schemes_contract_and_lag(cfg: Robot3Config) -> None:
    freqs = (0.8, 3.0, 8.0)
    result = studies.pulse_schemes(cfg, freqs_hz=freqs, settle_s=0.3, min_measure_s=0.3)
    assert result["freq_hz"] == list(freqs)
    assert set(result["phase_deg"]) == CONTRACT_SCHEMES
    assert set(result["magnitude"]) == CONTRACT_SCHEMES
    for key in CONTRACT_SCHEMES:
        phases = result["phase_deg"][key]
        assert len(phases) == len(freqs) == len(result["magnitude"][key])
        assert all(p < 0.0 for p in phases), (key, phases)
        assert result["magnitude"][key][0] == pytest.approx(1.0, abs=0.05)  # normalised
    simple = result["phase_deg"]["simple_50"]
    assert all(a > b for a, b in itertools.pairwise(simple))
    # the seed's Figure 39 ordering at the highest frequency: continuous lags least,
    # predicted PWM at 50 Hz less than simple PWM at 50 Hz
    last = {k: v[-1] for k, v in result["phase_deg"].items()}
    assert last["continuous_50"] > last["predicted_50"] > last["simple_50"]


def test_scheme_config_packs_slots_at_100_hz(cfg: Robot3Config) -> None:
    fast = studies.scheme_config(cfg, "simple_100")
    assert fast.llc.pwm_hz == 100 and fast.llc.slots.spacing == 1
    slow = studies.scheme_config(cfg, "predicted_50")
    assert slow.llc.pulse_scheme == "predicted" and slow.llc.slots == cfg.llc.slots
    pfm = studies.scheme_config(cfg, "pfm_5ms")
    assert pfm.llc.pfm_pulse_ticks == 40


# ---- the command ----------------------------------------------------------------------------
def test_cli_valve_timing_json_and_plot(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["study", "valve-timing", "--json", "--out", str(tmp_path / "plots")]) == 0
    result = _json(capsys)
    assert set(result) == {"pwm_hz", "points"}
    assert isinstance(result["points"], list)
    assert all(set(p) == {"duty", "open", "close"} for p in result["points"])
    assert (tmp_path / "plots" / "valve-timing.png").stat().st_size > 10_000


def test_cli_valve_curve_json_and_plot(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["study", "valve-curve", "--json", "--out", str(tmp_path)]) == 0
    result = _json(capsys)
    assert {"pwm_hz", "zero_force_duty", "points", "sigmoid"} <= set(result)
    assert result["pwm_hz"] == 50
    assert (tmp_path / "valve-curve.png").stat().st_size > 10_000


def test_cli_pulse_schemes_json_and_plot(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["study", "pulse-schemes", "--json", "--freqs", "1,6", "--out", str(tmp_path)]) == 0
    result = _json(capsys)
    assert result["freq_hz"] == [1.0, 6.0]
    phase = result["phase_deg"]
    assert isinstance(phase, dict) and set(phase) == CONTRACT_SCHEMES
    assert all(len(v) == 2 for v in phase.values())
    assert (tmp_path / "pulse-schemes.png").stat().st_size > 10_000


def test_cli_without_out_writes_nothing(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["study", "valve-timing"]) == 0
    assert "valve timing at 80 Hz" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []


def test_cli_bad_options_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "pulse-schemes", "--freqs", "0"]) == 2
    assert main(["study", "valve-curve", "--pwm-hz", "30"]) == 2

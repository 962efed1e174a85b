"""`robot3 replay`: a lockstep run replays without a difference; a tampered one shows where."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import pytest

from config import load_config
from config.schema import Robot3Config
from hal.replay import ReplayHal, ReplaySampleMissing
from hlc.scenarios import Command
from mcaplog import topics as T
from mcaplog.reader import LoggedMessage, iter_run, scan_file
from mcaplog.writer import RunLogWriter
from protocol import catalog as cat
from protocol.codec import decode_frame, decode_message, encode
from protocol.session import HlcSession
from replay.hlc import load_hlc
from replay.run import open_process
from timeline.lockstep import run_lockstep
from tools.cli import main
from tools.progress import ProgressBar, render
from tools.replay_cmd import KeyControl, KeyReader, Pacer

TICKS_PER_SECOND = 8000


def _record(directory: Path, *extra: str) -> Path:
    assert main(["sim", "--speed", "max", "--duration", "1", "--log", str(directory), "--json",
                 "--scenario", "valve-sweep", *extra]) == 0
    return directory


@pytest.fixture(scope="module")
def simple_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _record(tmp_path_factory.mktemp("simple") / "run")


def _json(capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, out
    result = json.loads(out[-1])
    assert isinstance(result, dict)
    return result


Edit = Callable[[LoggedMessage], bytes | None]
DROP = b""


def _rewrite(src: Path, dst: Path, process: str, edit: Edit) -> None:
    """A copy of `process`'s file with some messages' data replaced (`edit` returns None to
    keep a message, DROP to leave it out)."""
    scan, messages = scan_file(src / f"{process}.mcap")
    with RunLogWriter(dst, process, metadata=scan.metadata) as writer:  # type: ignore[arg-type]
        for m in messages:
            data = edit(m)
            if data is DROP:
                continue
            writer.write(m.topic, m.log_time_ns, m.data if data is None else data, m.publish_time_ns)


# ---- into the LLC -----------------------------------------------------------------------------
def _assert_llc_clean(run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert main(["replay", str(run), "--into", "llc", "--json"]) == 0
    r = _json(capsys)
    assert r["ticks_compared"] == TICKS_PER_SECOND and r["periods"] == 80
    assert r["command_frames_fed"] > 0 and r["frames_without_duties"] == 0
    for check in ("link", "duties"):
        assert r[check]["ticks_compared"] == TICKS_PER_SECOND
        assert r[check]["ticks_differing"] == 0 and r[check]["duty_frames_differing"] == 0
        assert r[check]["first_differences"] == []
    sent = r["link"]["sent"]
    assert sent["frames_compared"] > 80 and sent["periods_compared"] == 80
    assert sent["differences"] == 0 and sent["header_differences"] == 0
    assert r["differences"] == 0


def test_llc_replay_of_a_lockstep_run_has_no_difference(simple_run: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    _assert_llc_clean(simple_run, capsys)


def test_llc_replay_of_a_predicted_pwm_run_has_no_difference(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    run = _record(tmp_path / "run", "--set", "llc.pulse_scheme=predicted")
    assert open_process(run, "llc").config.llc.pulse_scheme == "predicted"
    _assert_llc_clean(run, capsys)


class _TwoJointsInPosition:
    """L2.ctf in position mode, R1.ctf in position + feed-forward (GAINS, ENABLE, then the
    same JOINT_SETPOINTS every period); every other joint disabled (tests/test_position_mode.py)."""

    name = "position-two"

    def __init__(self, cfg: Robot3Config) -> None:
        names = [j.name for j in cfg.robot.joints]
        self.joints = {names.index("L2.ctf"): cat.MODE_POSITION, names.index("R1.ctf"): cat.MODE_POSITION_FF}
        # 12-bit set-points: mid-range for the others, 60 % / 35 % of the range for these two
        self.position = [2048] * len(names)
        for k, fraction in zip(self.joints, (0.6, 0.5), strict=True):
            self.position[k] = round(fraction * 4095)
        self.stiffness, self.damping = 10.0, 1.0

    def on_session(self, session: HlcSession) -> None:
        for k, mode in self.joints.items():
            session.submit(cat.Gains(txn=0, joint=k, stiffness=self.stiffness, damping=self.damping,
                                     feedforward=0.25 if mode == cat.MODE_POSITION_FF else 0.0))
            session.submit(cat.Enable(txn=0, joint_mask=1 << k, mode=mode))

    def commands(self, period: int, sensor: cat.SensorFrame | None) -> list[Command]:
        return [cat.JointSetpoints(position=tuple(self.position))]


def test_llc_replay_of_a_position_mode_run_has_no_difference_and_logs_the_law(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The link check's law is the LLC's own (CommandedLaw.from_config): ENABLE's position
    modes, GAINS and JOINT_SETPOINTS replay tick for tick, and /llc/joints shows per frame what
    the spring law did (mode, set-point, torque, velocity, fault)."""
    cfg = load_config(None, ["sim.suspended=true"])
    scenario = _TwoJointsInPosition(cfg)
    run = tmp_path / "run"
    result = run_lockstep(cfg, scenario, 1.0, consume=lambda f: None, log_dir=run)
    assert result.hlc.session.counters.txn_ok >= 4  # both joints' GAINS and ENABLE
    _assert_llc_clean(run, capsys)

    spec = T.BY_NAME["/llc/joints"]
    frames = [T.decode(spec, m.data) for m in iter_run(run, topics=["/llc/joints"])]
    assert len(frames) == 80
    others = [j for j in range(len(cfg.robot.joints)) if j not in scenario.joints]
    for k, mode in scenario.joints.items():
        jc = cfg.robot.joints[k]
        want = jc.min_rad + (jc.max_rad - jc.min_rad) * scenario.position[k] / 4095.0
        on = [i for i, f in enumerate(frames) if f["mode"][k] != cat.MODE_DISABLED]
        assert on and on == list(range(on[0], 80)) and on[0] < 20  # from its ENABLE on, for good
        for f in frames[on[0]:]:
            assert f["mode"][k] == mode and f["fault"][k] == 0
            assert f["setpoint"][k] == pytest.approx(want, abs=1e-6)  # float32 of the command
            assert math.isfinite(f["torque"][k]) and math.isfinite(f["velocity"][k])
        for f in frames[:on[0]]:  # disabled: no set-point, torque or velocity of the law
            assert math.isnan(f["setpoint"][k]) and math.isnan(f["torque"][k]) and f["fault"][k] == 0
        # the torque is the spring law's own: it changes as the joint moves toward its set-point
        assert len({round(f["torque"][k], 4) for f in frames[on[0]:]}) > 10
    for f in frames:
        assert all(f["mode"][j] == cat.MODE_DISABLED and math.isnan(f["setpoint"][j]) for j in others)


def test_a_flipped_mask_bit_is_reported_at_its_tick(simple_run: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    codec = T.codec(T.BY_NAME["/llc/ticks"])
    frame, slot, valve = 37, 42, 5

    def flip(m: LoggedMessage) -> bytes | None:
        if m.topic != "/llc/ticks":
            return None
        body = codec.decode(m.data)
        if body["first_tick"] != frame * 100:
            return None
        masks = list(body["valve_mask"])
        masks[slot] ^= 1 << valve
        return codec.encode((body["first_tick"], body["tick_hz"], masks, body["adc_channel"],
                             body["adc_raw"], body["adc_tick"]))

    _rewrite(simple_run, tmp_path / "tampered", "llc", flip)
    capsys.readouterr()
    assert main(["replay", str(tmp_path / "tampered"), "--into", "llc", "--json"]) == 1
    r = _json(capsys)
    for check in ("link", "duties"):  # the scheduler's output, not the commands: both see it
        c = r[check]
        assert c["ticks_differing"] == 1 and c["frames_differing"] == 1
        [d] = c["first_differences"]
        assert d["tick"] == frame * 100 + slot and d["valves"] == [valve]
        assert int(d["recorded"], 16) ^ int(d["replayed"], 16) == 1 << valve
        assert d["valve_names"][0].endswith(("ext", "flex"))
    assert r["differences"] == 2


def test_a_log_from_before_takes_named_their_sensor_frame_and_stop_still_replays(
        simple_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """/llc/takes without `sensor` and `valves_stopped` (logs from before the tick adopted the
    node's hand-offs): the newest sensor frame sent is read, and the stops are not fed to the
    duties check; a lockstep run replays as cleanly as before."""
    topic = T.BY_NAME["/llc/takes"]

    def older(m: LoggedMessage) -> bytes | None:
        if m.topic != "/llc/takes":
            return None
        body = T.decode(topic, m.data)
        assert "sensor" in body and "valves_stopped" in body
        return json.dumps({k: body[k] for k in ("period", "tick", "kind", "frames")}).encode()

    _rewrite(simple_run, tmp_path / "older", "llc", older)
    _assert_llc_clean(tmp_path / "older", capsys)


def test_a_what_if_replay_under_another_pulse_scheme_differs_in_the_scheduler(
        simple_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert main(["replay", str(simple_run), "--into", "llc", "--json",
                 "--set", "llc.pulse_scheme=predicted"]) == 1
    r = _json(capsys)
    assert r["pulse_scheme"] == "predicted" and r["overrides"] == ["llc.pulse_scheme=predicted"]
    for check in ("link", "duties"):  # the same commands, other valve edges: both checks see it
        assert r[check]["ticks_differing"] > 0 and r[check]["duty_frames_differing"] == 0
    assert main(["replay", str(simple_run), "--into", "llc", "--config", "x.toml"]) == 2
    assert "--set" in capsys.readouterr().err


def test_a_frame_missing_from_the_recording_is_refused(simple_run: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    codec = T.codec(T.BY_NAME["/llc/ticks"])

    def drop(m: LoggedMessage) -> bytes | None:
        keep = m.topic != "/llc/ticks" or codec.decode(m.data)["first_tick"] != 5000
        return None if keep else DROP

    _rewrite(simple_run, tmp_path / "gap", "llc", drop)
    assert main(["replay", str(tmp_path / "gap"), "--into", "llc"]) == 2
    err = capsys.readouterr().err
    assert "tick 5100, expected 5000" in err and "frame 50" in err


def test_a_sample_that_was_not_recorded_is_refused() -> None:
    hal = ReplayHal(channels=4, bits=12, valves=8)
    hal.load_frame(100, channel=[1, 2], raw=[111, 222], tick_offset=[0, 3])
    out = [0] * 4
    hal.read_channels(100, (1,), out)
    hal.read_channels(103, (2,), out)
    assert out == [0, 111, 222, 0]
    with pytest.raises(ReplaySampleMissing, match="tick 101 samples channel 1"):
        hal.read_channels(101, (1,), out)
    hal.forget()
    with pytest.raises(ReplaySampleMissing, match="no frame"):
        hal.read_channels(100, (1,), out)


def test_llc_only_options_are_refused(simple_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(simple_run), "--into", "llc", "--loop"]) == 2
    assert "--loop" in capsys.readouterr().err
    assert main(["replay", str(simple_run / "nothing"), "--into", "llc"]) == 2
    assert "no such file" in capsys.readouterr().err


# ---- into the HLC -----------------------------------------------------------------------------
def test_hlc_replay_of_a_lockstep_run_has_no_difference(simple_run: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert main(["replay", str(simple_run), "--into", "hlc", "--json"]) == 0
    r = _json(capsys)
    assert r["scenario"] == "valve-sweep" and r["steps_recorded"] == 80 and r["steps_compared"] == 80
    assert r["frames_compared"] > 70
    assert r["differences"] == 0 and r["header_differences"] == 0 and r["session_id_differences"] == 0


def test_hlc_replay_window(simple_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    assert main(["replay", str(simple_run), "--into", "hlc", "--start", "0.5", "--until", "0.8",
                 "--json"]) == 0
    r = _json(capsys)
    assert 35 <= r["steps_before_start"] <= 41 and 20 <= r["steps_compared"] <= 26
    assert r["differences"] == 0


def test_an_edited_command_is_reported_with_its_period(simple_run: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    rec = load_hlc(open_process(simple_run, "hlc"))
    step = rec.steps[30]
    [old] = [raw for raw in step.sent if isinstance(decode_message(decode_frame(raw)), cat.DutyCycles)]
    frame = decode_frame(old)
    message = decode_message(frame)
    assert isinstance(message, cat.DutyCycles)
    duty = list(message.duty)
    duty[7] = (duty[7] + 10) % 101
    new = encode(cat.DutyCycles(duty=tuple(duty)), frame.seq, frame.credit, frame.ack)
    link = T.codec(T.BY_NAME["/hlc/link"])

    def edit(m: LoggedMessage) -> bytes | None:
        if m.topic != "/hlc/link":
            return None
        body = link.decode(m.data)
        if body["direction"] != 1 or bytes(body["raw"]) != old:
            return None
        return link.encode((1, body["msg_type"], body["seq"], body["result"], new))

    _rewrite(simple_run, tmp_path / "edited", "hlc", edit)
    capsys.readouterr()
    assert main(["replay", str(tmp_path / "edited"), "--into", "hlc", "--json"]) == 1
    r = _json(capsys)
    assert r["differences"] == 1 and r["steps_differing"] == 1
    [d] = r["first_differences"]
    assert d["period"] == step.period and d["recorded"] == d["replayed"] == "DUTY_CYCLES"
    assert d["field"] == "duty[7]"
    assert d["recorded_value"] == duty[7] and d["replayed_value"] == message.duty[7]


def test_an_open_loop_run_needs_its_duty_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv = tmp_path / "duty.csv"
    csv.write_text("period," + ",".join(f"valve_{i}" for i in range(48)) + "\n"
                   "0," + ",".join(["30"] * 48) + "\n5," + ",".join(["70"] * 48) + "\n")
    run = tmp_path / "run"
    assert main(["sim", "--speed", "max", "--duration", "0.3", "--hal", "null", "--log", str(run),
                 "--scenario", "open-loop", "--duty-file", str(csv), "--json"]) == 0
    capsys.readouterr()
    assert main(["replay", str(run), "--into", "hlc"]) == 2
    assert "--duty-file" in capsys.readouterr().err
    assert main(["replay", str(run), "--into", "hlc", "--duty-file", str(csv), "--json"]) == 0
    assert _json(capsys)["differences"] == 0
    assert main(["replay", str(run), "--into", "llc", "--json"]) == 0


# ---- keys, pace and progress ------------------------------------------------------------------
def test_key_control_pauses_steps_and_quits() -> None:
    keys = KeyControl()
    assert keys.take_step() and keys.take_step()
    keys.feed(" ")
    assert keys.paused and not keys.take_step()
    keys.feed("ss")
    assert keys.take_step() and keys.take_step() and not keys.take_step()
    keys.feed("s ")  # resuming forgets the steps granted
    assert not keys.paused and keys.steps == 0 and keys.take_step()
    keys.feed("x")  # other keys do nothing
    assert keys.take_step()
    keys.feed("s")  # a step while running is not stored
    assert keys.steps == 0
    keys.feed("q")
    assert keys.quit and not keys.take_step()


class _Keys:
    """A scripted keyboard: each read returns the next string."""

    def __init__(self, *script: str) -> None:
        self.script = list(script)
        self.reads = 0

    def read(self, timeout_s: float) -> str:
        self.reads += 1
        return self.script.pop(0) if self.script else ""


def test_pacer_obeys_the_keys() -> None:
    from replay.hlc import HlcStep

    step = HlcStep(0, 0)
    reader = _Keys("", " ", "", "s", "", "q")
    pacer = Pacer(None, KeyControl(), cast(KeyReader, reader))
    assert pacer(0, step)  # running
    assert pacer(1, step)  # paused by " ", waits, then "s" runs one step
    assert not pacer(2, step)  # still paused, then "q"
    assert reader.script == []


def test_progress_bar() -> None:
    assert render("replay", 25, 100, 50.0) == ("replay  [######..................]  25.0%  "
                                               "25/100 periods  50 periods/s")
    assert render("replay", 7, None, None) == "replay  7 periods"

    class Stream:
        def __init__(self) -> None:
            self.text = ""

        def write(self, s: str) -> None:
            self.text += s

        def flush(self) -> None:
            pass

        def isatty(self) -> bool:
            return False

    quiet = Stream()
    ProgressBar("x", quiet)(1, 2)  # type: ignore[arg-type]
    assert quiet.text == ""
    now = [0.0]
    shown = Stream()
    bar = ProgressBar("x", shown, enabled=True, clock=lambda: now[0])  # type: ignore[arg-type]
    now[0] = 1.0
    bar(10, 20)
    bar(11, 20)  # within the redraw interval: skipped
    now[0] = 2.0
    bar(20, 20)
    bar.close()
    assert shown.text.count("\r") == 2 and "10/20" in shown.text and "20/20" in shown.text
    assert shown.text.endswith("\n")

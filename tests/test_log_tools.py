"""`robot3 log info|check|export|plot|merge` on logs written synthetically with `RunLogWriter`."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from mcaplog import topics as T
from mcaplog.cdr import CdrCodec, MessageDef
from mcaplog.clock import estimate_offset
from mcaplog.reader import scan_file
from mcaplog.writer import Attachment, RunLogWriter, WriterOptions
from tools.cli import main

T0 = 1_700_000_000_000_000_000  # a log never starts in 1970
FRAME_NS = 12_500_000  # 80 Hz
TICKS_PER_FRAME = 100
JOINTS = 24
FAST_FLUSH = WriterOptions(flush_interval_ns=50_000_000)  # many small chunks: truncation keeps some


# /llc/joints as logs before the law's per-joint record wrote it (mode the last field): the tools
# must keep reading those
OLD_JOINT_PERIOD = CdrCodec(MessageDef(T.JOINT_PERIOD.name, T.JOINT_PERIOD.fields[:7]))


def enc(topic: str, values: Any) -> bytes:
    t = T.BY_NAME[topic]
    if t.message is not None:
        return T.codec(t).encode(values)
    return T.encode_json(t, values)


def ticks_frame(i: int, first_tick: int) -> bytes:
    masks = [(1 if k < 50 else 0) | (8 if k < 10 else 0) | (1 << 12 if i % 2 else 0)
             for k in range(TICKS_PER_FRAME)]
    return enc("/llc/ticks", {"first_tick": first_tick, "tick_hz": 8000, "valve_mask": masks,
                              "adc_channel": [1, 2, 3], "adc_raw": [i * 10, i * 10 + 1, i * 10 + 2],
                              "adc_tick": [0, 33, 66]})


def status(tick: int, dropped: int) -> dict[str, Any]:
    return {"tick": tick, "overruns": 0, "late_p50_us": 3.5, "late_p99_us": 9.0, "late_max_us": 20.0,
            "frames_dropped": dropped, "law_runs": tick // 100, "bad_duty": 0,
            "link": {"crc": 1, "rx": {"ok": tick}}, "log_dropped": 1}


def event(t_ns: int, level: int, text: str) -> dict[str, Any]:
    return {"timestamp": {"sec": t_ns // 10**9, "nsec": t_ns % 10**9}, "level": level, "message": text,
            "name": "llc.test", "file": "x.py", "line": 1}


def write_run(d: Path, frames: int = 20, gap_at: int | None = None, bad_body: bool = False,
              backwards: bool = False) -> Path:
    meta = {"robot3.run": {"command": "test"}, "robot3.clock": {"source": "simulated"}}
    with RunLogWriter(d, "llc", metadata={**meta, "robot3.run": {"process": "llc"}}, options=FAST_FLUSH,
                      attachments=[Attachment("robot.xml", "text/xml", b"<mujoco/>")]) as llc, \
            RunLogWriter(d, "sim", metadata={**meta, "robot3.run": {"process": "sim"}},
                         options=FAST_FLUSH) as sim:
        tick = 0
        for i in range(frames):
            t = T0 + i * FRAME_NS
            if gap_at is not None and i == gap_at:
                tick += 2 * TICKS_PER_FRAME  # one frame's ticks never logged
            llc.write("/llc/ticks", t, ticks_frame(i, tick))
            tick += TICKS_PER_FRAME
            angles = [0.1 * j + 0.01 * i for j in range(JOINTS)]
            llc.write("/llc/joints", t, OLD_JOINT_PERIOD.encode({
                "first_tick": tick, "pot_raw": [2000] * JOINTS, "angle": angles, "strain_raw": [100] * 18,
                "duty_extensor": [50] * JOINTS, "duty_flexor": [0] * JOINTS, "mode": [1] * JOINTS}))
            sim.write("/sim/joints", t + 1000, enc("/sim/joints", {
                "tick": tick, "angle": [a + 0.005 for a in angles], "velocity": [0.0] * JOINTS,
                "torque": [0.0] * JOINTS}))
            sim.write("/sim/body", t + 2000, enc("/sim/body", (0.01 * i, 0.0, 0.2, 0.0, 0.0, 0.1)))
            sim.write("/sim/air", t + 3000, enc("/sim/air", {"tick": tick,
                                                             "chamber_pressure": [1.0] * (2 + 2 * (i == 3))}))
            if i % 5 == 0:
                st_time = t - (30 * FRAME_NS if backwards and i == 10 else 0)
                llc.write("/llc/status", st_time, enc("/llc/status", status(tick, i // 5)))
        if bad_body:
            sim.write("/sim/body", T0 + frames * FRAME_NS, b"\x00\x01\x00\x00abc")
        end = T0 + frames * FRAME_NS
        llc.write("/llc/events", T0 + 5 * FRAME_NS, enc("/llc/events", event(T0, 3, "valve 3 stuck")))
        llc.write("/llc/events", T0 + 6 * FRAME_NS, enc("/llc/events", event(T0, 2, "mode change")))
        llc.write("/llc/events", T0 + 7 * FRAME_NS, enc("/llc/events", event(T0, 4, "overrun burst")))
        llc.write("/llc/log_stats", end, enc("/llc/log_stats", {"records": 1, "dropped": 4, "bytes": 10}))
        sim.write("/sim/log_stats", end, enc("/sim/log_stats", {"records": 1, "dropped": 0, "bytes": 10}))
    return d


def run_json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> tuple[int, dict[str, Any]]:
    code = main(argv)
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, out  # exactly one JSON object
    result = json.loads(out[0])
    assert isinstance(result, dict)
    return code, result


# ---- info ----------------------------------------------------------------------------------------
def test_info_reports_topics_rates_metadata_drops_and_faults(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    run = write_run(tmp_path / "run", frames=81)
    code, r = run_json(capsys, ["log", "info", str(run), "--json"])
    assert code == 0 and r["complete"] is True
    assert [Path(f["file"]).name for f in r["files"]] == ["llc.mcap", "sim.mcap"]
    ticks = r["topics"]["/llc/ticks"]
    assert ticks["count"] == 81 and ticks["duration_s"] == pytest.approx(1.0)
    assert ticks["rate_hz"] == pytest.approx(80.0)
    assert ticks["first_ns"] == T0 and ticks["last_ns"] == T0 + 80 * FRAME_NS
    llc_file = r["files"][0]
    assert llc_file["complete"] and llc_file["topics"]["/llc/joints"]["count"] == 81
    assert "/sim/body" not in llc_file["topics"]
    assert r["metadata"] == ["robot3.clock", "robot3.run"] and r["attachments"] == ["robot.xml"]
    assert r["dropped"] == {"llc": {"log_stats": 4, "frames_dropped": 16, "log_dropped": 1},
                            "sim": {"log_stats": 0}}
    assert r["faults"]["count"] == 2
    assert [f["message"] for f in r["faults"]["first"]] == ["valve 3 stuck", "overrun burst"]


def test_missing_path_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for sub in ("info", "check"):
        assert main(["log", sub, str(tmp_path / "nope")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "no such file" in err[0]
    (tmp_path / "empty").mkdir()
    assert main(["log", "info", str(tmp_path / "empty")]) == 2
    assert "no .mcap files" in capsys.readouterr().err


# ---- check ---------------------------------------------------------------------------------------
def test_check_passes_a_valid_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = write_run(tmp_path / "run")
    code, r = run_json(capsys, ["log", "check", str(run), "--json"])
    assert (code, r["ok"], r["complete"], r["problems"]) == (0, True, True, [])
    assert r["ticks"] == {"frames": 20, "first_tick": 0, "end_tick": 2000, "gaps": 0, "overlaps": 0,
                          "stalls": 0, "skipped": 0}
    assert main(["log", "check", str(run)]) == 0
    assert "OK" in capsys.readouterr().out


def test_check_reports_a_tick_gap_with_its_ticks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = write_run(tmp_path / "run", gap_at=7)
    code, r = run_json(capsys, ["log", "check", str(run), "--json"])
    assert code == 1 and not r["ok"] and r["complete"]
    assert r["problem_counts"] == {"tick_gap": 1}
    (gap,) = r["problems"]
    assert (gap["expected_tick"], gap["first_tick"], gap["missing"]) == (700, 900, 200)
    assert "700..899" in gap["detail"] and gap["topic"] == "/llc/ticks"
    assert main(["log", "check", str(run)]) == 1
    assert "tick_gap" in capsys.readouterr().out


def test_check_reports_an_overlap_and_bad_adc_ticks(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    with RunLogWriter(tmp_path, "llc") as w:
        w.write("/llc/ticks", T0, ticks_frame(0, 0))
        w.write("/llc/ticks", T0 + FRAME_NS, ticks_frame(1, 60))  # ticks 60..99 again
        bad = enc("/llc/ticks", {"first_tick": 160, "tick_hz": 8000, "valve_mask": [0] * 100,
                                 "adc_channel": [1], "adc_raw": [5], "adc_tick": [100]})
        w.write("/llc/ticks", T0 + 2 * FRAME_NS, bad)
    code, r = run_json(capsys, ["log", "check", str(tmp_path / "llc.mcap"), "--json"])
    assert code == 1 and r["problem_counts"] == {"adc_tick": 1, "tick_overlap": 1}
    overlap = next(p for p in r["problems"] if p["kind"] == "tick_overlap")
    assert (overlap["expected_tick"], overlap["first_tick"], overlap["repeated"]) == (100, 60, 40)
    assert next(p for p in r["problems"] if p["kind"] == "adc_tick")["offsets"] == [100]


def test_check_reports_a_bad_message_and_time_going_backwards(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    run = write_run(tmp_path / "run", bad_body=True, backwards=True)
    code, r = run_json(capsys, ["log", "check", str(run), "--json"])
    assert code == 1 and r["problem_counts"] == {"schema": 1, "time_order": 1}
    schema = next(p for p in r["problems"] if p["kind"] == "schema")
    assert schema["topic"] == "/sim/body" and "BodyPose" in schema["detail"]
    order = [p for p in r["problems"] if p["kind"] == "time_order"]
    assert {p["topic"] for p in order} == {"/llc/status"}
    assert order[0]["log_time_ns"] == T0 + 10 * FRAME_NS - 30 * FRAME_NS


def test_check_reports_unknown_topics_and_sequence_gaps(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    from mcap.writer import Writer

    path = tmp_path / "other.mcap"
    with path.open("wb") as stream:
        w: Any = Writer(stream)
        w.start()
        body = T.BY_NAME["/sim/body"]
        sid = w.register_schema(body.schema_name, body.schema_encoding, body.schema_data())
        ch = w.register_channel("/sim/body", "cdr", sid)
        foo = w.register_channel("/foo", "json", 0)
        for i, seq in enumerate([0, 1, 3, 4]):
            w.add_message(ch, T0 + i, enc("/sim/body", (0, 0, 0, 0, 0, 0)), T0 + i, seq)
        w.add_message(foo, T0 + 9, b"{}", T0 + 9, 0)
        w.finish()
    code, r = run_json(capsys, ["log", "check", str(path), "--json"])
    assert code == 1 and r["problem_counts"] == {"sequence": 1, "unknown_topic": 1}
    seq = next(p for p in r["problems"] if p["kind"] == "sequence")
    assert (seq["expected"], seq["sequence"]) == (2, 3)


def test_check_recovers_a_truncated_file_and_says_what_was_lost(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    run = write_run(tmp_path / "run", frames=81)
    _, full = run_json(capsys, ["log", "info", str(run / "llc.mcap"), "--json"])
    cut_dir = tmp_path / "cut"
    shutil.copytree(run, cut_dir)
    data = (run / "llc.mcap").read_bytes()
    (cut_dir / "llc.mcap").write_bytes(data[: len(data) * 6 // 10])
    code, r = run_json(capsys, ["log", "check", str(cut_dir), "--json"])
    assert code == 1 and not r["complete"]
    assert r["problem_counts"] == {"incomplete": 1}
    llc = next(f for f in r["files"] if f["file"].endswith("llc.mcap"))
    assert not llc["complete"] and llc["error"]
    assert 0 < llc["messages"] < full["messages"]
    assert llc["last_ns"] < full["last_ns"]
    assert llc["bytes"] == len(data) * 6 // 10
    assert 0 < llc["lost_bytes"] < llc["bytes"] and llc["readable_bytes"] + llc["lost_bytes"] == llc["bytes"]
    (problem,) = r["problems"]
    assert problem["messages"] == llc["messages"] and problem["last_ns"] == llc["last_ns"]
    code, i = run_json(capsys, ["log", "info", str(cut_dir), "--json"])
    assert code == 0 and i["complete"] is False


# ---- export --------------------------------------------------------------------------------------
def read_csv(path: Path) -> list[list[str]]:
    with path.open(newline="") as f:
        return list(csv.reader(f))


def test_export_writes_one_csv_per_topic(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = write_run(tmp_path / "run")
    out = tmp_path / "csv"
    code, r = run_json(capsys, ["log", "export", str(run), "--out", str(out), "--json"])
    assert code == 0
    rows = {Path(f["file"]).name: f["rows"] for f in r["files"]}
    assert rows["llc_ticks.csv"] == 20 * TICKS_PER_FRAME and rows["llc_ticks_samples.csv"] == 60
    assert rows["sim_body.csv"] == 20 and rows["llc_status.csv"] == 4

    ticks = read_csv(out / "llc_ticks.csv")
    assert ticks[0] == ["log_time_ns", "tick", "valve_mask"]
    assert ticks[1 + 105] == [str(T0 + FRAME_NS), "105", str(1 | 8 | 1 << 12)]
    assert ticks[1 + 160] == [str(T0 + FRAME_NS), "160", str(1 << 12)]
    samples = read_csv(out / "llc_ticks_samples.csv")
    assert samples[0] == ["tick", "channel", "raw"] and samples[1 + 4] == ["133", "2", "11"]

    body = read_csv(out / "sim_body.csv")
    assert body[0] == ["log_time_ns", "x", "y", "z", "roll", "pitch", "yaw"]
    assert float(body[3][1]) == pytest.approx(0.02) and body[3][0] == str(T0 + 2 * FRAME_NS + 2000)
    air = read_csv(out / "sim_air.csv")  # a sequence as wide as its longest instance
    assert air[0] == ["log_time_ns", "tick", *(f"chamber_pressure_{i}" for i in range(4))]
    assert air[1][2:] == ["1.0", "1.0", "", ""] and air[4][2:] == ["1.0"] * 4
    joints = read_csv(out / "llc_joints.csv")
    assert joints[0][:3] == ["log_time_ns", "first_tick", "pot_raw_0"] and "angle_23" in joints[0]
    assert "mode_23" in joints[0] and "setpoint_0" not in joints[0]  # an older log: no law record
    status_rows = read_csv(out / "llc_status.csv")
    assert {"link.crc", "link.rx.ok", "frames_dropped"} <= set(status_rows[0])
    assert status_rows[2][status_rows[0].index("link.rx.ok")] == "600"


def test_export_topics_and_window(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = write_run(tmp_path / "run")
    out = tmp_path / "csv"
    code, _ = run_json(capsys, ["log", "export", str(run), "--out", str(out),
                                "--topics", "/llc/ticks,/sim/body", "--start", "0.05", "--end", "0.1",
                                "--json"])
    assert code == 0
    assert sorted(p.name for p in out.iterdir()) == ["llc_ticks.csv", "llc_ticks_samples.csv", "sim_body.csv"]
    ticks = read_csv(out / "llc_ticks.csv")
    assert ticks[1][1] == "400" and ticks[-1][1] == "799"  # frames 4..7: 50 ms .. 100 ms
    assert len(read_csv(out / "sim_body.csv")) == 1 + 4
    assert main(["log", "export", str(run), "--out", str(out), "--topics", "/nope"]) == 2
    assert "unknown topic" in capsys.readouterr().err


# ---- plot ----------------------------------------------------------------------------------------
def test_plot_joints_valves_and_fields(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = write_run(tmp_path / "run")
    png = tmp_path / "plots" / "joints.png"
    code, r = run_json(capsys, ["log", "plot", str(run), "--out", str(png), "--joints", "L1.ctf,R2.ft",
                                "--valves", "0-5,12", "--json"])
    assert code == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 30_000
    assert r["panels"] == ["joint L1.ctf", "joint R2.ft", "valves 0,1,2,3,4,5,12"]
    assert r["points"] == 2 * 20 * 2 + 20 * TICKS_PER_FRAME
    png2 = tmp_path / "body.png"
    code, r = run_json(capsys, ["log", "plot", str(run), "--out", str(png2), "--topic", "/sim/body",
                                "--fields", "x,z", "--start", "0.1", "--json"])
    assert code == 0 and png2.stat().st_size > 15_000 and r["points"] == 2 * 12
    png3 = tmp_path / "elem.png"
    assert main(["log", "plot", str(run), "--out", str(png3), "--topic", "/llc/joints",
                 "--fields", "angle[3],duty_extensor[0]"]) == 0
    assert png3.stat().st_size > 15_000


def test_plot_refuses_unknown_joints_and_empty_requests(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    run = write_run(tmp_path / "run", frames=3)
    out = str(tmp_path / "x.png")
    assert main(["log", "plot", str(run), "--out", out, "--joints", "L9.zz"]) == 2
    assert "L9.zz" in capsys.readouterr().err
    assert main(["log", "plot", str(run), "--out", out]) == 2
    assert main(["log", "plot", str(run), "--out", out, "--valves", "70"]) == 2
    capsys.readouterr()
    assert not Path(out).exists()


# ---- merge and the clock offset -------------------------------------------------------------------
def test_merge_a_simulated_run_orders_everything_and_keeps_metadata(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = write_run(tmp_path / "run")
    out = tmp_path / "merged.mcap"
    code, r = run_json(capsys, ["log", "merge", str(run), "--out", str(out), "--json"])
    assert code == 0 and r["clock"]["offset_ns"] == 0 and "simulation" in r["clock"]["source"]
    scan, msgs = scan_file(out)
    src = [scan_file(run / n)[1] for n in ("llc.mcap", "sim.mcap")]
    assert scan.complete and len(msgs) == r["messages"] == sum(len(s) for s in src)
    times = [m.log_time_ns for m in msgs]
    assert times == sorted(times)
    assert sorted((m.topic, m.log_time_ns, m.data) for m in msgs) == \
        sorted((m.topic, m.log_time_ns, m.data) for s in src for m in s)
    # same name, different contents: one per process; same contents: once
    assert scan.metadata["llc/robot3.run"] == {"process": "llc"}
    assert scan.metadata["sim/robot3.run"] == {"process": "sim"}
    assert scan.metadata["robot3.clock"] == {"source": "simulated"} and "robot3.merge" in scan.metadata
    assert [a.name for a in scan.attachments] == ["robot.xml"]
    code, c = run_json(capsys, ["log", "check", str(out), "--json"])
    assert code == 0 and c["ticks"]["frames"] == 20


OFFSET_NS = 3_210_000_123  # the HLC's clock runs this far ahead of the LLC's


Frames = list[tuple[int, int, bytes]]


def link_frames(n: int, asymmetric_ns: int = 0) -> tuple[Frames, Frames]:
    """(llc, hlc) link frames: every 5 ms each end sends one; the wire takes 1 ms plus jitter
    (the same minimum both ways, plus `asymmetric_ns` HLC->LLC). Bytes repeat every 256 frames."""
    llc: Frames = []
    hlc: Frames = []
    for k in range(n):
        jitter = (k * 7919) % 5 * 150_000
        down = bytes([k % 256, 0xD0, 0])
        sent = T0 + k * 5_000_000
        llc.append((sent, 1, down))
        hlc.append((sent + 1_000_000 + jitter + OFFSET_NS, 0, down))
        up = bytes([k % 256, 0x0F, 0])
        sent_h = T0 + OFFSET_NS + k * 5_000_000 + 2_000_000
        hlc.append((sent_h, 1, up))
        llc.append((sent_h - OFFSET_NS + 1_000_000 + asymmetric_ns + (jitter * 3) % 600_000, 0, up))
    return llc, hlc


def test_offset_estimate_recovers_a_known_offset() -> None:
    llc, hlc = link_frames(600)
    est = estimate_offset(llc, hlc)
    assert est is not None
    assert abs(est.offset_ns - OFFSET_NS) < 1_000
    assert est.matched == 1200 and est.matched_down == est.matched_up == 600
    assert est.delay_down_ns[0] == pytest.approx(1_000_000, abs=1_000)
    assert est.delay_down_ns[1] == pytest.approx(1_600_000, abs=1_000)
    lo, hi = est.offset_bounds_ns
    assert lo <= OFFSET_NS <= hi
    # asymmetric wires: the estimate is off by half the asymmetry, still within the bounds
    skewed = estimate_offset(*link_frames(600, asymmetric_ns=400_000))
    assert skewed is not None and skewed.offset_ns == pytest.approx(OFFSET_NS - 200_000, abs=1_000)
    assert skewed.offset_bounds_ns[0] <= OFFSET_NS <= skewed.offset_bounds_ns[1]
    assert estimate_offset(llc[:1], []) is None


def test_merge_two_machines_shifts_the_hlc_onto_the_llc_clock(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    llc_frames, hlc_frames = link_frames(300)
    link = T.codec(T.BY_NAME["/llc/link"])
    with RunLogWriter(run, "llc") as llc, RunLogWriter(run, "hlc") as hlc:
        for w, frames in ((llc, llc_frames), (hlc, hlc_frames)):
            for t, direction, raw in sorted(frames):
                body = {"direction": direction, "msg_type": 1, "seq": raw[0], "result": "ok",
                        "raw": list(raw)}
                w.write(f"/{w.process}/link", t, link.encode(body))
        for k in range(10):  # the same instant on both clocks
            llc.write("/llc/status", T0 + k * 100_000_000, enc("/llc/status", status(k, 0)))
            hlc.write("/hlc/state", T0 + OFFSET_NS + k * 100_000_000 + 50_000, enc("/hlc/state", {
                "period": k, "scenario": "stand", "link_state": "up", "sensor_frames": k,
                "last_first_tick": -1, "plan": {}}))
    out = tmp_path / "merged.mcap"
    code, r = run_json(capsys, ["log", "merge", str(run), "--out", str(out), "--json"])
    assert code == 0
    clock = r["clock"]
    assert clock["source"] == "link frames" and clock["matched_frames"] == 600
    assert abs(clock["offset_ns"] - OFFSET_NS) < 1_000
    assert clock["delay_llc_to_hlc_ns"]["min"] == pytest.approx(1_000_000, abs=1_000)
    _, msgs = scan_file(out)
    order = [(m.topic, m.log_time_ns) for m in msgs if m.topic in ("/llc/status", "/hlc/state")]
    assert [t for t, _ in order] == ["/llc/status", "/hlc/state"] * 10  # interleaved on one clock
    assert all(abs(b[1] - a[1] - 50_000) < 1_000 for a, b in zip(order[::2], order[1::2], strict=True))
    code, r = run_json(capsys, ["log", "merge", str(run), "--out", str(out), "--offset-ns", "0", "--json"])
    assert code == 0 and r["clock"] == {"offset_ns": 0, "source": "override"}
    _, msgs = scan_file(out)
    assert [m.topic for m in msgs if m.topic in ("/llc/status", "/hlc/state")][-10:] == ["/hlc/state"] * 10
    assert main(["log", "merge", str(run), "--out", str(run / "llc.mcap")]) == 2
    assert "overwrite" in capsys.readouterr().err

"""The catalog of every topic a robot3 run logs: name, who writes it, schema, rate, meaning.

High-rate topics are ROS 2 messages in CDR (`ros2msg` schemas, `mcaplog.cdr`), low-rate ones
JSON with a JSON schema, text events Foxglove's well-known `foxglove.Log` (as JSON). The writer
registers exactly these; `robot3 log check` validates against them; docs/LOGS.md is generated
from them (`python -m mcaplog.docgen`). Two are pinned by the contracts: `/llc/ticks` and
`/sim/body`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Literal

from mcaplog.cdr import CdrCodec, Field, MessageDef
from mcaplog.errors import SchemaError

Process = Literal["llc", "hlc", "sim"]

TICKS = MessageDef("robot3/Ticks", (
    Field("first_tick", "uint64", comment="tick index of this frame's first tick"),
    Field("tick_hz", "uint32"),
    Field("valve_mask", "uint64", 0, "one entry per tick of the frame; bit i = valve i energized"),
    Field("adc_channel", "uint16", 0, "one entry per analog sample taken in this frame"),
    Field("adc_raw", "uint16", 0, "raw counts, same order"),
    Field("adc_tick", "uint32", 0, "tick of each sample, as an offset from first_tick"),
), "One scheduler frame (N = tick_hz / pwm_hz ticks): every tick's valve mask and every sample.")

DUTY_DISABLED = 255  # a duty (%) field's value when the joint was disabled

JOINT_PERIOD = MessageDef("robot3/JointPeriod", (
    Field("first_tick", "uint64", comment="first tick of the PWM period these values belong to"),
    Field("pot_raw", "uint16", 0, "per joint (config order): the pot's counts sampled this frame"),
    Field("angle", "float32", 0, "per joint: rad, scaled from pot_raw over the joint range"),
    Field("strain_raw", "uint16", 0, "per strain channel (config order, 3 per leg): counts"),
    Field("duty_extensor", "uint8", 0, "per joint: commanded duty (%) of the extensor valve; 255 "
          "when the joint was disabled"),
    Field("duty_flexor", "uint8", 0, "per joint: commanded duty (%) of the flexor valve; 255 when "
          "disabled"),
    Field("mode", "uint8", 0, "per joint: the law's mode, 0 disabled, 1 open-loop, 2 position, "
          "3 position + feed-forward (ENABLE's MODE_*; logs before the set-points: 0 or 1)"),
    # appended with the position law; older logs end after `mode` (`decode` reads them)
    Field("setpoint", "float32", 0, "per joint: rad, the position set-point the law used; NaN "
          "outside the position modes"),
    Field("torque", "float32", 0, "per joint: N m, the torque the law commanded after the joint "
          "limits; NaN outside the position modes and when faulted"),
    Field("velocity", "float32", 0, "per joint: rad/s, the law's filtered velocity estimate; NaN "
          "when the spring law did not run for the joint (open-loop, disabled) or faulted"),
    Field("fault", "uint8", 0, "per joint: the spring law's latched fault, 0 none, 1 pot at 0, 2 pot "
          "at full scale, 3 jump (slipped pot), 4 numeric; 0 outside the position modes"),
), "Per PWM period and joint: sensors raw and scaled, what the law commanded and why: mode, "
   "set-point, torque, velocity estimate and fault, captured in the tick that ran the law.")

LINK_FRAME = MessageDef("robot3/LinkFrame", (
    Field("direction", "uint8", comment="0 received, 1 sent"),
    Field("msg_type", "uint8", comment="catalog id (protocol/catalog.py); 0 when it did not decode"),
    Field("seq", "uint8", comment="header sequence number; 0 when it did not decode"),
    Field("result", "string", comment="ok | repaired | crc | cobs | header | payload | stale | ..."),
    Field("raw", "uint8", 0, "the frame's bytes on the wire, COBS and delimiter included"),
), "Every frame on the HLC<->LLC link, as bytes, with the decode result.")

BODY_POSE = MessageDef("robot3/BodyPose", (
    Field("x", "float64", comment="m, world frame: +x forward (rostral), +y left, +z up"),
    Field("y", "float64"),
    Field("z", "float64"),
    Field("roll", "float64", comment="rad"),
    Field("pitch", "float64"),
    Field("yaw", "float64"),
), "Ground-truth body pose of the simulated plant.")

BODY_TWIST = MessageDef("robot3/BodyTwist", (
    Field("tick", "uint64"),
    Field("linear", "float64", 3, "m/s, world frame"),
    Field("angular", "float64", 3, "rad/s, world frame"),
), "Ground-truth body velocity of the simulated plant.")

SIM_JOINTS = MessageDef("robot3/SimJoints", (
    Field("tick", "uint64"),
    Field("angle", "float64", 0, "rad per joint, config order"),
    Field("velocity", "float64", 0, "rad/s"),
    Field("torque", "float64", 0, "N m the air applied over the step"),
), "Ground-truth joint state of the simulated plant.")

SIM_AIR = MessageDef("robot3/SimAir", (
    Field("tick", "uint64"),
    Field("chamber_pressure", "float32", 0, "Pa gauge, per joint (extensor, flexor) pairs"),
), "Ground-truth chamber pressures of the simulated plant.")

SIM_FEET = MessageDef("robot3/SimFeet", (
    Field("tick", "uint64"),
    Field("force", "float32", 0, "N, world frame, per leg (fx, fy, fz), config leg order"),
    Field("contact", "bool", 0, "per leg: the foot touches ground or terrain"),
), "Ground-truth foot contact forces of the simulated plant.")

# Foxglove's well-known log message, JSON-encoded (https://docs.foxglove.dev: foxglove.Log).
FOXGLOVE_LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object",
                      "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                      "required": ["sec", "nsec"]},
        "level": {"type": "integer", "description": "1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
        "message": {"type": "string"},
        "name": {"type": "string", "description": "the process and part that logged it"},
        "file": {"type": "string"},
        "line": {"type": "integer"},
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def _object(title: str, props: dict[str, tuple[str, str]], required: bool = True,
            optional: tuple[str, ...] = ()) -> dict[str, Any]:
    """A flat JSON schema: props name -> (json type, description); `optional`: fields a log
    written before they existed lacks (readers take their absence)."""
    return {
        "title": title,
        "type": "object",
        "properties": {k: {"type": t, "description": d} for k, (t, d) in props.items()},
        "required": [k for k in props if k not in optional] if required else [],
    }


LLC_STATUS_SCHEMA = _object("robot3.LlcStatus", {
    "tick": ("integer", "tick at which this was taken"),
    "overruns": ("integer", "ticks that started more than one tick late, since start"),
    "late_p50_us": ("number", "median tick lateness since start"),
    "late_p99_us": ("number", ""),
    "late_max_us": ("number", ""),
    "frames_dropped": ("integer", "scheduler frames the queue dropped (consumer behind)"),
    "law_runs": ("integer", ""),
    "bad_duty": ("integer", "duties out of range refused by the scheduler"),
    "link": ("object", "session counters of the LLC's end of the link"),
    "log_dropped": ("integer", "records the log hand-off dropped (writer behind)"),
})
LLC_STATUS_SCHEMA["properties"]["late_histogram"] = {
    "type": "object", "description": "once a second: tick lateness counts since start, in [0, e0), "
    "[e0, e1), ... [e_last, inf) for edges_us (counts has one more entry than edges_us)"}
LLC_STATUS_SCHEMA["properties"]["estop"] = {  # not required: logs from before ESTOP lack it
    "type": "boolean", "description": "ESTOP engaged by the HLC (latched until released)"}
# not required: logs from before the sensor reference lack them
LLC_STATUS_SCHEMA["properties"]["loop_latency_ms"] = {
    "type": "number", "description": "the newest loop latency: from the tick that sampled a sensor "
    "frame's last channel to the tick at which the LLC took a command computed from it (absent until "
    "one is taken)"}
LLC_STATUS_SCHEMA["properties"]["command_age"] = {
    "type": "integer", "description": "that command's age: the period taking it minus the "
    "sensor frame's period (1 when the loop keeps up)"}
LLC_TAKE_SCHEMA = _object("robot3.LlcTake", {
    "period": ("integer", "the LLC period it happened in"),
    "tick": ("integer", "the tick at whose start the tick thread adopted what the node changed then "
                        "(the hand-off's own tick when it changed nothing)"),
    "kind": ("string", "boundary (the period's boundary step) or arrival (command frames taken as "
                       "they arrived, between boundaries)"),
    "frames": ("integer", "command frames taken: those of /llc/link direction 0 logged since the "
                          "previous take"),
    "sensor": ("integer", "the period of the sensor frame whose pot counts the node read (-1: none "
                          "sent yet, the live samples; absent in older logs)"),
    "valves_stopped": ("boolean", "the scheduler's stop (watchdog, ESTOP) in force from the tick on "
                                  "(absent in older logs)"),
}, optional=("sensor", "valves_stopped"))
HLC_STATE_SCHEMA = _object("robot3.HlcState", {
    "period": ("integer", "HLC period index"),
    "scenario": ("string", ""),
    "link_state": ("string", "the session's state"),
    "sensor_frames": ("integer", "sensor frames received"),
    "last_first_tick": ("integer", "first_tick of the newest sensor frame (-1: none)"),
    "plan": ("object", "the scenario's own state (set-points, gait state as they exist)"),
})
HLC_COMMAND_SCHEMA = _object("robot3.HlcCommand", {
    "period": ("integer", "HLC period in which it was sent"),
    "message": ("string", "catalog message name"),
    "fields": ("object", "the decoded fields as sent"),
})
HLC_CMD_VEL_SCHEMA = _object("robot3.HlcCmdVel", {
    "walking": ("boolean", "the gait runs: the robot has stood up and the pilot takes commands (what "
                           "arrived before is not followed)"),
    "taken": ("boolean", "a new teleop command was taken this period (it went to the velocity command's "
                         "limiter at this period's time)"),
    "seq": ("integer", "the taken command's sequence number at the teleop input (-1: none taken)"),
    "source": ("string", "where the taken command came from: live (a Foxglove client on /cmd_vel), "
                         "keyboard, replay; none when none was taken"),
    "vx": ("number", "the taken command's forward speed, m/s, body frame (0 when none taken); before "
                     "the limits"),
    "vy": ("number", "its sideways speed, m/s, +y left"),
    "yaw_rate": ("number", "its yaw rate, rad/s, positive turns left"),
    "output_vx": ("number", "what the gait follows this period (the limiter's output: limited, ramped, "
                            "stop after hlc.command.timeout_s without a new command), m/s"),
    "output_vy": ("number", "the limiter's output, sideways, m/s"),
    "output_yaw_rate": ("number", "the limiter's output, yaw rate, rad/s"),
    "timed_out": ("boolean", "the newest command is older than hlc.command.timeout_s: the limiter ramps "
                             "to a stop"),
    "commands_refused": ("integer", "commands the limiter refused (not finite), this session's gait"),
    "commands_clamped": ("integer", "commands the limiter clamped to its limits, this session's gait"),
    "command_timeouts": ("integer", "lapses of hlc.command.timeout_s, this session's gait"),
    "accepted": ("integer", "commands the teleop input accepted, every source, since start"),
    "refused": ("integer", "commands the teleop input refused as malformed: not finite, or beyond 10 m/s or "
                           "20 rad/s (hlc/teleop/command.py)"),
    "bad_messages": ("integer", "/cmd_vel messages that did not decode as a Twist"),
})
LOG_STATS_SCHEMA = _object("robot3.LogStats", {
    "records": ("integer", "records the writer has written to this file"),
    "dropped": ("integer", "records the producer's hand-off dropped, since start"),
    "bytes": ("integer", "bytes of this file so far"),
})


@dataclass(frozen=True)
class Topic:
    name: str
    process: Process
    rate: str
    description: str
    message: MessageDef | None = None  # CDR topics
    json_schema: dict[str, Any] | None = None  # JSON topics

    def __post_init__(self) -> None:
        if (self.message is None) == (self.json_schema is None):
            raise SchemaError(f"topic {self.name}: exactly one of message and json_schema")

    @property
    def schema_name(self) -> str:
        if self.message is not None:
            return self.message.name
        assert self.json_schema is not None
        return str(self.json_schema["title"])

    @property
    def schema_encoding(self) -> str:
        return "ros2msg" if self.message is not None else "jsonschema"

    @property
    def message_encoding(self) -> str:
        return "cdr" if self.message is not None else "json"

    def schema_data(self) -> bytes:
        if self.message is not None:
            return self.message.ros2msg().encode()
        return json.dumps(self.json_schema, sort_keys=True).encode()


def _events(process: Process) -> Topic:
    return Topic(f"/{process}/events", process, "on change",
                 "faults, state changes, parameter changes (old and new value), as text",
                 json_schema=FOXGLOVE_LOG_SCHEMA)


def _stats(process: Process) -> Topic:
    return Topic(f"/{process}/log_stats", process, "1 Hz and at the end",
                 "the log's own health: records written, records dropped by the hand-off",
                 json_schema=LOG_STATS_SCHEMA)


TOPICS: tuple[Topic, ...] = (
    Topic("/llc/ticks", "llc", "one per frame (80 Hz)", "every tick's valve mask and every analog "
          "sample with its tick, nothing decimated (pinned)", message=TICKS),
    Topic("/llc/joints", "llc", "one per frame (80 Hz)", "per joint: pot and strain counts, scaled "
          "angle, commanded duties and mode", message=JOINT_PERIOD),
    Topic("/llc/link", "llc", "every frame", "every frame the LLC sent or received", message=LINK_FRAME),
    Topic("/llc/status", "llc", "10 Hz", "scheduler lateness and overruns, counters, link counters",
          json_schema=LLC_STATUS_SCHEMA),
    Topic("/llc/takes", "llc", "every hand-off to the node (two or three a period)",
          "each period boundary and each arrival of command frames the LLC's node took, with its tick: "
          "what `robot3 replay --into llc` re-runs", json_schema=LLC_TAKE_SCHEMA),
    _events("llc"),
    _stats("llc"),
    Topic("/hlc/link", "hlc", "every frame", "every frame the HLC sent or received", message=LINK_FRAME),
    Topic("/hlc/commands", "hlc", "every command", "every command the HLC sent, decoded",
          json_schema=HLC_COMMAND_SCHEMA),
    Topic("/hlc/state", "hlc", "one per period (80 Hz)", "the HLC's estimates and plans as they exist",
          json_schema=HLC_STATE_SCHEMA),
    Topic("/hlc/cmd_vel", "hlc", "one per period of scenario teleop (80 Hz)",
          "teleop's velocity command: what the pilot took this period (a new arrival from the Foxglove "
          "app or the keyboard), what the gait follows (the limiter's output, its counts), the teleop "
          "input's counters; what `robot3 replay --into hlc` feeds back", json_schema=HLC_CMD_VEL_SCHEMA),
    _events("hlc"),
    _stats("hlc"),
    Topic("/sim/body", "sim", "sim.truth_hz (100 Hz)", "ground-truth body pose (pinned)", message=BODY_POSE),
    Topic("/sim/body_twist", "sim", "sim.truth_hz", "ground-truth body velocity", message=BODY_TWIST),
    Topic("/sim/joints", "sim", "sim.truth_hz", "ground-truth joint angles, velocities, torques",
          message=SIM_JOINTS),
    Topic("/sim/air", "sim", "sim.truth_hz", "ground-truth chamber pressures", message=SIM_AIR),
    Topic("/sim/feet", "sim", "sim.truth_hz", "ground-truth foot forces and contacts", message=SIM_FEET),
    _stats("sim"),
)
BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}


def topics_of(process: Process) -> tuple[Topic, ...]:
    return tuple(t for t in TOPICS if t.process == process)


_CODECS: dict[str, CdrCodec] = {}

# Messages that grew by appending fields: name -> how many fields the older versions had, newest
# first. `decode` reads an older message with that prefix and gives the appended sequences as
# empty lists (scalars as None), so readers that index fields by name keep working on old logs.
_OLDER: dict[str, tuple[int, ...]] = {
    JOINT_PERIOD.name: (7,),  # before setpoint, torque, velocity, fault
}
_OLDER_CODECS: dict[tuple[str, int], CdrCodec] = {}


def codec(topic: Topic) -> CdrCodec:
    """The (cached) CDR codec of a CDR topic."""
    if topic.message is None:
        raise SchemaError(f"topic {topic.name} is JSON, not CDR")
    found = _CODECS.get(topic.message.name)
    if found is None:
        found = _CODECS[topic.message.name] = CdrCodec(topic.message)
    return found


_JSON_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,), "array": (list,), "string": (str,), "boolean": (bool,),
    "integer": (int,), "number": (int, float),
}


def validate_json(schema: dict[str, Any], value: Any, where: str = "") -> None:
    """Check `value` against the subset of JSON schema the catalog uses (type, properties,
    required), raising SchemaError naming the first field that is wrong."""
    expected = schema.get("type")
    if expected is not None:
        kinds = _JSON_TYPES[expected]
        bad_bool = isinstance(value, bool) and expected in ("integer", "number")
        if not isinstance(value, kinds) or bad_bool:
            raise SchemaError(f"{where or 'message'}: expected {expected}, got {type(value).__name__}")
    if isinstance(value, dict):
        for key in schema.get("required", ()):
            if key not in value:
                raise SchemaError(f"{where or 'message'}: missing required field {key!r}")
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                validate_json(sub, value[key], f"{where}.{key}" if where else key)


def _decode_older(message: MessageDef, data: bytes | memoryview) -> dict[str, Any] | None:
    """`data` as an older version of `message` (`_OLDER`), with the appended fields filled in
    (sequences empty, scalars None); None if it is no older version either."""
    for count in _OLDER.get(message.name, ()):
        key = (message.name, count)
        found = _OLDER_CODECS.get(key)
        if found is None:
            found = _OLDER_CODECS[key] = CdrCodec(MessageDef(message.name, message.fields[:count]))
        try:
            value = found.decode(data)
        except SchemaError:
            continue
        for f in message.fields[count:]:
            value[f.name] = None if f.length is None else []
        return value
    return None


def encode_json(topic: Topic, value: dict[str, Any]) -> bytes:
    return json.dumps(value, separators=(",", ":")).encode()


def decode(topic: Topic, data: bytes | memoryview) -> dict[str, Any]:
    """Decode and validate one message of `topic` (SchemaError if it does not fit)."""
    if topic.message is not None:
        try:
            return codec(topic).decode(data)
        except SchemaError:
            older = _decode_older(topic.message, data)
            if older is None:
                raise
            return older
    assert topic.json_schema is not None
    try:
        value = json.loads(bytes(data))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SchemaError(f"{topic.name}: not JSON: {exc}") from None
    validate_json(topic.json_schema, value)
    return dict(value)


LINK_TOPIC: dict[str, Topic] = {"llc": BY_NAME["/llc/link"], "hlc": BY_NAME["/hlc/link"]}

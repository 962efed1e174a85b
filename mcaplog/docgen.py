"""docs/LOGS.md from the topic catalog: `python -m mcaplog.docgen > docs/LOGS.md`.

A test keeps the file equal to this output, so the document cannot drift from what is written.
"""

from __future__ import annotations

import sys

from mcaplog.topics import TOPICS, Topic

INTRO = """\
# Logs: every topic and field

Generated from `mcaplog/topics.py` by `python -m mcaplog.docgen`; do not edit by hand.

## Files

`--log DIR` makes `DIR` a run directory. Each process writes its own file: `llc.mcap` (the
LLC), `hlc.mcap` (the HLC) and `sim.mcap` (the simulated plant, written from the process that
hosts it: the LLC's, or the lockstep run's). With `log.rotate_mb` or `log.rotate_s` a file
continues as `llc-001.mcap`, `llc-002.mcap`, ... The tools (`robot3 log ...`) take a file or
the directory.

- Chunked and zstd-compressed (`log.compression`); a chunk closes at `log.chunk_kib` or after
  `log.flush_ms` (250 ms) of log time, whichever comes first, and is then handed to the OS: a
  crash or `kill -9` loses at most the last 250 ms. A clean stop (end of run, Ctrl-C, SIGTERM)
  writes the summary and footer. The writer is a separate process fed through a pipe
  (`mcaplog/handoff.py`): if the controller dies, even by `kill -9`, the writer still
  finishes the file with everything that reached the pipe.
- Nothing is written from the tick: the tick fills preallocated frames that the LLC's link
  thread (or the lockstep loop) encodes and hands over. A writer that falls behind makes the
  hand-off drop records; they are counted on `/<process>/log_stats` and `/llc/status`.

## Time

`log_time` is Unix ns (the contract). A tick's log time is `time0_ns + tick / tick_hz`, with
`time0_ns` in the `robot3.clock` metadata record. In simulation one clock serves all three
files: the wall time at the run's start plus the simulated time. On the robot each process
uses its own wall clock; `robot3 log merge` estimates the LLC-HLC offset from the link frames
both sides logged (the same bytes, sent by one and received by the other).

## Metadata and attachments

| record | keys |
|---|---|
| `robot3.run` | `process`, `version`, `command` (the command line), `python`, `host` |
| `robot3.config` | `json`: the resolved config after every `--set`, as JSON |
| `robot3.clock` | `source` (`simulated` or `realtime`), `time0_ns`, `tick_hz` |

`sim.mcap` carries the MJCF the plant ran (`robot3.mjcf.xml`) and the strain calibration
(`strain_calibration.json`) as attachments.

## Encodings

High-rate topics are ROS 2 messages (`ros2msg` schemas, CDR little-endian), so Foxglove plots
them without plugins; low-rate records are JSON with a JSON schema; events are Foxglove's
well-known `foxglove.Log` (JSON). Arrays: `T[]` is a sequence, `T[N]` a fixed array.
"""


def topic_section(topic: Topic) -> str:
    lines = [f"### `{topic.name}`", "",
             f"{topic.description[0].upper()}{topic.description[1:]}.", "",
             f"- written by: {topic.process}; rate: {topic.rate}",
             f"- schema `{topic.schema_name}` ({topic.schema_encoding}), messages {topic.message_encoding}",
             ""]
    if topic.message is not None:
        if topic.message.description:
            lines += [topic.message.description, ""]
        lines += ["```", topic.message.ros2msg().rstrip("\n"), "```", ""]
    else:
        assert topic.json_schema is not None
        lines += ["| field | type | meaning |", "|---|---|---|"]
        required = set(topic.json_schema.get("required", ()))
        for name, prop in topic.json_schema["properties"].items():
            mark = "" if name in required else " (optional)"
            lines.append(f"| `{name}` | {prop.get('type', '')}{mark} | {prop.get('description', '')} |")
        lines.append("")
    return "\n".join(lines)


def render() -> str:
    parts = [INTRO]
    for process, title in (("llc", "LLC (`llc.mcap`)"), ("hlc", "HLC (`hlc.mcap`)"),
                           ("sim", "Simulated plant (`sim.mcap`)")):
        parts.append(f"## {title}\n")
        parts += [topic_section(t) for t in TOPICS if t.process == process]
    return "\n".join(parts).rstrip("\n") + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())

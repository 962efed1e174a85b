"""Key presses to velocity commands: the keyboard's pure core.

`parse_keys` turns a terminal's bytes into key names, arrows included (their escape sequences
may arrive split across reads, so an unfinished one is handed back to be continued);
`key_to_command` steps a command by one key. The shell that reads the terminal is
hlc/teleop/keyboard.py.

    up, w          forward faster (or back slower)      down, s      the reverse
    left, a        yaw rate more to the left            right, d     more to the right
    q, shift+left  sideways more to the left            e, shift+right  more to the right
    space          stop
"""

from __future__ import annotations

from config.schema import TeleopConfig
from hlc.command import STOP, VelocityCommand

ESC = 0x1B
_ARROWS = {ord("A"): "up", ord("B"): "down", ord("C"): "right", ord("D"): "left"}
_SHIFT = 2  # xterm's modifier parameter: 1 + the modifier bits, shift = 1
_LONGEST_SEQUENCE = 16  # a CSI longer than any key's is line noise, not a key still arriving

# key -> the steps it adds to (forward, sideways, yaw rate); left and forward are positive
_STEPS: dict[str, tuple[int, int, int]] = {
    "up": (1, 0, 0), "w": (1, 0, 0), "down": (-1, 0, 0), "s": (-1, 0, 0),
    "q": (0, 1, 0), "shift+left": (0, 1, 0), "e": (0, -1, 0), "shift+right": (0, -1, 0),
    "left": (0, 0, 1), "a": (0, 0, 1), "right": (0, 0, -1), "d": (0, 0, -1),
}
STOP_KEYS = frozenset({"space"})


def key_to_command(key: str, current: VelocityCommand, cfg: TeleopConfig) -> VelocityCommand:
    """`current` stepped by one press of `key`, each field held within the keyboard's maximum;
    a key that means nothing leaves it as it is."""
    if key in STOP_KEYS:
        return STOP
    steps = _STEPS.get(key)
    if steps is None:
        return current
    forward, sideways, yaw = steps
    return VelocityCommand(
        _stepped(current.vx, forward, cfg.key_speed_step_m_s, cfg.key_max_speed_m_s),
        _stepped(current.vy, sideways, cfg.key_speed_step_m_s, cfg.key_max_speed_m_s),
        _stepped(current.yaw_rate, yaw, cfg.key_yaw_step_rad_s, cfg.key_max_yaw_rad_s))


def _stepped(value: float, steps: int, size: float, top: float) -> float:
    if steps == 0:
        return value
    # rounded, so ten steps of 0.01 are 0.1 and back to exactly 0, not 1.3e-18
    return round(min(top, max(-top, value + steps * size)), 9)


def parse_keys(data: bytes, final: bool = False) -> tuple[list[str], bytes]:
    """The keys in `data`, and the unfinished escape sequence it ends with (b"" when none), to
    be put before the next read's bytes. `final`: no more bytes are coming soon, so an
    unfinished sequence is the escape key itself (pressed alone).

    Keys: "up", "down", "left", "right" (CSI or SS3 arrows), "shift+" those, "space",
    "escape", a printable character lower-cased, "unknown" for any other sequence or byte."""
    keys: list[str] = []
    i = 0
    while i < len(data):
        if data[i] != ESC:
            keys.append(_plain(data[i]))
            i += 1
            continue
        key, used = _escape(data[i:])
        if used == 0:  # unfinished
            if not final:
                return keys, bytes(data[i:])
            key, used = "escape", 1
        keys.append(key)
        i += used
    return keys, b""


def _plain(byte: int) -> str:
    if byte == 0x20:
        return "space"
    if 0x20 < byte < 0x7F:
        return chr(byte).lower()  # caps lock on is no other command
    return "unknown"


def _escape(seq: bytes) -> tuple[str, int]:
    """The key an escape sequence at the start of `seq` stands for, and its length (0: it is
    not finished in `seq`)."""
    if len(seq) < 2:
        return "", 0
    kind = seq[1]
    if kind == ord("O"):  # SS3: arrows in the terminal's application mode
        if len(seq) < 3:
            return "", 0
        return _ARROWS.get(seq[2], "unknown"), 3
    if kind != ord("["):
        return "escape", 1  # ESC then a key (alt+key): the escape, the key read next
    j = 2
    while j < len(seq) and 0x20 <= seq[j] <= 0x3F:  # parameters, then intermediates
        j += 1
    if j >= len(seq):
        return ("unknown", j) if j >= _LONGEST_SEQUENCE else ("", 0)
    if not 0x40 <= seq[j] <= 0x7E:  # not a CSI after all: drop what was read, resync here
        return "unknown", j
    return _csi_key(seq[2:j], seq[j]), j + 1


def _csi_key(params: bytes, final: int) -> str:
    arrow = _ARROWS.get(final)
    if arrow is None:
        return "unknown"
    parts = params.split(b";")
    if params in (b"", b"1"):
        return arrow
    if len(parts) == 2 and parts[0] == b"1" and parts[1] == str(_SHIFT).encode():
        return f"shift+{arrow}"
    return "unknown"  # ctrl-, alt-arrows: not ours, better ignored than guessed

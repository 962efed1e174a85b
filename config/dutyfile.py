"""The `--duty-file` CSV of the contracts (scenario `open-loop`), read and checked strictly.

Header `period,valve_0,...,valve_{V-1}`; each row: a 0-based PWM period and the duty of every
valve in whole percent (0..100), in force from that period until the next row. Any other
shape is refused with the line and column that are wrong; a bad file never drives a valve.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

from config.errors import ConfigError


class DutyFileError(ConfigError):
    """A duty file that cannot be used: the file, the line and why ("PATH:LINE: reason")."""

    def __init__(self, path: str, line: int, reason: str) -> None:
        super().__init__(path, str(line), reason)
        self.path = path
        self.line = line

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.reason}"


@dataclass(frozen=True)
class DutyRow:
    period: int
    duties: tuple[int, ...]


def read_duty_file(path: str | Path, valves: int) -> list[DutyRow]:
    name = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise DutyFileError(name, 0, f"cannot read: {exc.strerror}") from None
    return parse_duty_csv(text, valves, name)


def parse_duty_csv(text: str, valves: int, name: str = "<duty file>") -> list[DutyRow]:
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise DutyFileError(name, 1, "empty file: expected a header row")
    header = [cell.strip() for cell in rows[0]]
    expected = ["period", *(f"valve_{i}" for i in range(valves))]
    if header != expected:
        raise DutyFileError(name, 1, f"header must be period,valve_0,...,valve_{valves - 1} "
                                     f"({len(expected)} columns), got {len(header)} columns "
                                     f"starting {','.join(header[:3])}")
    out: list[DutyRow] = []
    last = -1
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != len(expected):
            raise DutyFileError(name, line, f"expected {len(expected)} columns, got {len(row)}")
        values = []
        for column, cell in zip(expected, row, strict=True):
            try:
                value = int(cell.strip())
            except ValueError:
                raise DutyFileError(name, line, f"{column}: {cell!r} is not an integer") from None
            values.append(value)
        period, duties = values[0], values[1:]
        if period < 0:
            raise DutyFileError(name, line, f"period {period} is negative")
        if period <= last:
            raise DutyFileError(name, line, f"period {period} does not follow period {last}")
        for index, duty in enumerate(duties):
            if not 0 <= duty <= 100:
                raise DutyFileError(name, line, f"valve_{index}: duty {duty} is outside 0..100")
        last = period
        out.append(DutyRow(period, tuple(duties)))
    if not out:
        raise DutyFileError(name, 2, "no duty rows after the header")
    return out

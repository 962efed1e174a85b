"""The recorders' compact JSON: the bytes `json.dumps` writes, a value at a time."""

from __future__ import annotations

import json
import math

from hypothesis import given
from hypothesis import strategies as st

from mcaplog.recorders import compact_json

scalars = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text()
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(), inner, max_size=4), max_leaves=12)


@given(st.dictionaries(st.text(), values, max_size=6))
def test_compact_json_is_json_dumps_byte_for_byte(body: dict[str, object]) -> None:
    assert compact_json(body) == json.dumps(body, separators=(",", ":")).encode()


def test_keys_json_dumps_would_convert_are_written_as_it_writes_them() -> None:
    body = {1: "a", "b": [math.inf], None: 2}
    assert compact_json(body) == json.dumps(body, separators=(",", ":")).encode()  # type: ignore[arg-type]

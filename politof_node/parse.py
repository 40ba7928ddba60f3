"""The text forms every configuration source shares (device URLs, rosparam, YAML, the
simulator's parameters), each parsed in one place."""
from __future__ import annotations

from typing import Any

TRUE_WORDS = frozenset({"1", "true", "yes", "on"})
FALSE_WORDS = frozenset({"0", "false", "no", "off"})


def parse_bool(value: Any) -> bool:
    """``value`` as a bool: text 1/0, true/false, yes/no, on/off (any case, spaces around
    ignored); anything that is not text by its truth value (YAML and rosparam give real
    booleans).  ValueError for any other text."""
    if not isinstance(value, str):
        return bool(value)
    v = value.strip().lower()
    if v in TRUE_WORDS:
        return True
    if v in FALSE_WORDS:
        return False
    raise ValueError(f"not a boolean (1/0, true/false, yes/no, on/off): {value!r}")


__all__ = ["parse_bool", "TRUE_WORDS", "FALSE_WORDS"]

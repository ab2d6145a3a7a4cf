"""One ``--set KEY=VALUE`` value, typed from the dataclass field it sets (shared by every tracker's params).

The params modules (tracker/bobby2/params.py, tracker/paper/params.py) decide which keys exist and how an
unknown one is refused; how a value's text becomes a bool, None, int or float is the same for all of
them, so it lives here once.
"""

from __future__ import annotations

from typing import Any

_TRUE, _FALSE = ("true", "1", "yes"), ("false", "0", "no")


def typed_value(item: str, text: str, annotation: str, error: type[Exception]) -> Any:
    """`text` as the type its field's `annotation` names (a string: the modules use postponed annotations).

    bool fields take true/false/1/0/yes/no; a field that may be None takes none/off; int and float
    fields take numbers. Raises `error` with one line naming `item` (the whole ``KEY=VALUE``) otherwise.
    """
    value = text.strip()
    low = value.lower()
    if annotation.startswith("bool"):
        if low not in _TRUE + _FALSE:
            raise error(f"--set {item!r}: {value!r} is not true/false")
        return low in _TRUE
    if "None" in annotation and low in ("none", "off"):
        return None
    try:
        return int(value) if annotation.startswith("int") else float(value)
    except ValueError:
        want = "an integer" if annotation.startswith("int") else "a number"
        raise error(f"--set {item!r}: {value!r} is not {want}") from None

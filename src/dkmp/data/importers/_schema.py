"""Validation of parsed TOML/JSON tables key by key, with errors naming the file and the key.

Used by the topic map and the labels file: each table names the keys it may hold, and any other
key is an error naming it, so a typo is never ignored.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dkmp.errors import InputError


class Table:
    """One table of a parsed file, with the keys it may hold.

    Parameters
    ----------
    file : Path
        For messages.
    data : object
        The parsed value; anything but a dict is an error.
    prefix : str
        The table's dotted name (``""`` for the top level).
    keys : tuple of str, or None
        The keys allowed here; any other is an error at once, before the values are checked,
        so a misspelt key is reported as such (not as a missing one). None allows any key.
    """

    def __init__(self, file: Path, data: object, prefix: str, keys: tuple[str, ...] | None) -> None:
        self.file = file
        self.prefix = prefix
        if not isinstance(data, dict):
            where = f"key '{prefix}'" if prefix else "the top level"
            raise InputError(f"{file}: {where}: expected a table, got {kind_of(data)}")
        self.data = data
        unknown = [k for k in data if keys is not None and k not in keys]
        if unknown:
            raise InputError(
                f"{file}: unknown key '{self.name(unknown[0])}' (known here: {', '.join(keys)})"
            )

    def name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def fail(self, key: str, problem: str) -> InputError:
        return InputError(f"{self.file}: key '{self.name(key)}': {problem}")

    def get(self, key: str, check: Callable[[Any], Any], default: Any = None) -> Any:
        """The value of ``key`` passed through ``check`` (which raises ValueError), or
        ``default`` when absent."""
        if key not in self.data:
            return default
        try:
            return check(self.data[key])
        except ValueError as exc:
            raise self.fail(key, str(exc)) from None

    def require(self, key: str, check: Callable[[Any], Any]) -> Any:
        if key not in self.data:
            raise self.fail(key, "missing (required)")
        return self.get(key, check)

    def table(self, key: str, keys: tuple[str, ...] | None, required: bool = False) -> Table | None:
        """The sub-table ``key`` allowing ``keys``, or None when absent (and not required)."""
        if key not in self.data:
            if required:
                raise self.fail(key, "missing (required table)")
            return None
        return Table(self.file, self.data[key], self.name(key), keys)


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """The parsed TOML file at ``path``; a missing, unreadable or malformed one is an
    :class:`InputError` naming the file (``what`` says which kind: "topic map", "lab")."""
    import tomllib

    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what} file") from None
    except (UnicodeDecodeError, IsADirectoryError) as exc:
        raise InputError(f"{path}: not a readable TOML file ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None


def kind_of(value: object) -> str:
    """A reader's word for the kind of a parsed TOML/JSON value."""
    kinds = {dict: "a table", list: "an array", str: "a text", bool: "a boolean"}
    kinds.update({int: "a number", float: "a number"})
    return f"{kinds.get(type(value), type(value).__name__)} ({value!r})"


def text(value: object) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"expected a non-empty text, got {value!r}")
    return value


def topic(value: object) -> str:
    name = text(value)
    if not name.startswith("/") or any(c.isspace() for c in name):
        raise ValueError(f"expected an absolute topic name such as '/pose', got {name!r}")
    return name


def frame_name(value: object) -> str:
    """A tf frame id without the leading '/' that tf2 ignores; raises ValueError."""
    name = text(value).lstrip("/")
    if not name or any(c.isspace() for c in name):
        raise ValueError(f"expected a tf frame id such as 'panda_link0', got {value!r}")
    return name


def number(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"expected a finite number, got {value!r}")
    return float(value)


def positive(value: object) -> float:
    x = number(value)
    if x <= 0:
        raise ValueError(f"expected a number > 0, got {value!r}")
    return x


def non_negative(value: object) -> float:
    x = number(value)
    if x < 0:
        raise ValueError(f"expected a number >= 0, got {value!r}")
    return x


def flag(value: object) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"expected true or false, got {value!r}")
    return value


def index(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"expected a whole number >= 0, got {value!r}")
    return value


def sign(value: object) -> float:
    if isinstance(value, bool) or value not in (1, -1):
        raise ValueError(f"expected 1 or -1, got {value!r}")
    return float(value)


def vector3(value: object) -> tuple[float, float, float]:
    """Three finite numbers (metres); raises ValueError."""
    if not isinstance(value, list) or len(value) != 3:
        raise ValueError(f"expected three numbers [x, y, z] in metres, got {value!r}")
    x, y, z = (number(v) for v in value)
    return x, y, z


def choice(options: tuple[str, ...]) -> Callable[[object], str]:
    def check(value: object) -> str:
        if value not in options:
            raise ValueError(f"expected one of {', '.join(options)}, got {value!r}")
        return str(value)

    return check


def ranges(value: object) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list) or not value:
        raise ValueError("expected a non-empty array of [start, stop] pairs in seconds")
    out = []
    for i, pair in enumerate(value):
        if not isinstance(pair, list) or len(pair) != 2:
            raise ValueError(f"entry {i}: expected [start, stop] in seconds, got {pair!r}")
        start, stop = (non_negative(v) for v in pair)
        if stop <= start:
            raise ValueError(f"entry {i}: stop {stop} s is not after start {start} s")
        if out and start < out[-1][1]:
            raise ValueError(f"entry {i}: starts at {start} s, before entry {i - 1} stops")
        out.append((start, stop))
    return tuple(out)

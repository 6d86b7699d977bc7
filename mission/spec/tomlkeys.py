"""How a mission file's keys are declared, checked and written: one `toml_key` per dataclass field.

A field declared `toml_key(table, rule, name, default=...)` is TOML key `name` of `[table]`; its `Rule` checks a
value into the field's type (every problem one `MissionError` line naming the key) and writes it back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any


class MissionError(ValueError):
    """A mission file problem, phrased as one line: `field: problem` (control characters that came from the
    user's file are escaped, so the message never spans lines)."""

    def __init__(self, message: str) -> None:
        super().__init__("".join(c if c.isprintable() else repr(c)[1:-1] for c in message))


def _quoted(key: object) -> str:
    """A user-given key as it appears in an error: bare if it is a plain name, else its repr."""
    return key if isinstance(key, str) and key.isidentifier() else repr(key)


def _finite_number(x: Any) -> bool:
    """A TOML int or float (not a bool) that is finite."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def toml_value(v: Any) -> str:
    """One value in TOML syntax."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


# --------------------------------------------------------------------------- rules: how one key is read
class Rule:
    """How one TOML key is checked (`read`) and written back (`write`); the default comes from the field."""

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        """The key's value from table `d` (named `path` in errors), or `default` if absent."""
        raise NotImplementedError

    def write(self, value: Any) -> str | None:
        """The value in TOML syntax; None leaves the key out."""
        return toml_value(value)


@dataclass(frozen=True)
class Num(Rule):
    """A finite number, optionally within [lo, hi] (`strict_lo`: > lo)."""

    lo: float | None = None
    hi: float | None = None
    strict_lo: bool = False

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        if key not in d:
            return default
        v = d[key]
        if not _finite_number(v):
            raise MissionError(f"{path}.{key}: must be a finite number, got {v!r}")
        lo = self.lo
        if lo is not None and (v < lo or (self.strict_lo and v == lo)):
            raise MissionError(f"{path}.{key}: must be {'>' if self.strict_lo else '>='} {lo}, got {v!r}")
        if self.hi is not None and v > self.hi:
            raise MissionError(f"{path}.{key}: must be <= {self.hi}, got {v!r}")
        return float(v)


@dataclass(frozen=True)
class Int(Rule):
    """An integer in [lo, hi]."""

    lo: int
    hi: int

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        if key not in d:
            return default
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, int) or not self.lo <= v <= self.hi:
            raise MissionError(f"{path}.{key}: must be an integer in [{self.lo}, {self.hi}], got {v!r}")
        return v


@dataclass(frozen=True)
class Vec(Rule):
    """A list of `n` finite numbers (`positive`: each > 0); required when the field has no default."""

    n: int
    positive: bool = False

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        if key not in d:
            if default is None:
                raise MissionError(f"{path}.{key}: missing (a list of {self.n} numbers)")
            return default
        v = d[key]
        if not isinstance(v, list) or len(v) != self.n or not all(_finite_number(x) for x in v):
            raise MissionError(f"{path}.{key}: must be a list of {self.n} finite numbers, got {v!r}")
        if self.positive and not all(x > 0 for x in v):
            raise MissionError(f"{path}.{key}: every value must be > 0, got {v!r}")
        return tuple(float(x) for x in v)


@dataclass(frozen=True)
class Bool(Rule):
    """true or false."""

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        if key not in d:
            return default
        if not isinstance(d[key], bool):
            raise MissionError(f"{path}.{key}: must be true or false, got {d[key]!r}")
        return d[key]


@dataclass(frozen=True)
class Str(Rule):
    """A string, optionally one of `choices`; `optional`: "" (or absent) is None and None is not written."""

    choices: tuple[str, ...] | None = None
    optional: bool = False

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        if key not in d:
            return default
        v = d[key]
        if not isinstance(v, str) or (self.choices and v not in self.choices):
            want = f"one of {', '.join(self.choices)}" if self.choices else "a string"
            raise MissionError(f"{path}.{key}: must be {want}, got {v!r}")
        return (v or None) if self.optional else v

    def write(self, value: Any) -> str | None:
        return None if value is None else toml_value(value)


@dataclass(frozen=True)
class Radii(Rule):
    """A non-empty list of positive numbers, kept largest first."""

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        radii = d.get(key, list(default))
        if not isinstance(radii, list) or not radii or not all(_finite_number(x) and x > 0 for x in radii):
            raise MissionError(f"{path}.{key}: must be a non-empty list of positive numbers, got {radii!r}")
        return tuple(sorted((float(x) for x in radii), reverse=True))


@dataclass(frozen=True)
class SecondsOrNever(Rule):
    """A number of seconds; a negative one (written -1.0) means never (None)."""

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        v = Num().read(d, key, path, -1.0)
        return None if v < 0 else v

    def write(self, value: Any) -> str | None:
        return toml_value(-1.0 if value is None else value)


@dataclass(frozen=True)
class Axes(Rule):
    """Per-axis values (N, E, D or roll, pitch, yaw), each >= 0: one number for all three, or a list of 3."""

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        if key not in d:
            return default
        v = d[key]
        values = [v] * 3 if _finite_number(v) else v
        if not (isinstance(values, list) and len(values) == 3 and all(_finite_number(x) and x >= 0 for x in values)):
            raise MissionError(f"{path}.{key}: must be a number >= 0 or a list of 3 numbers >= 0, got {v!r}")
        return tuple(float(x) for x in values)


@dataclass(frozen=True)
class Unset(Rule):
    """`inner`'s value, or -1 for "not set here" (None: the value comes from elsewhere, `meaning`); written -1.0."""

    inner: Rule
    meaning: str

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        if key not in d:
            return default
        if _finite_number(d[key]) and d[key] == -1:
            return None
        try:
            return self.inner.read(d, key, path, default)
        except MissionError as exc:
            raise MissionError(f"{exc} (or -1: {self.meaning})") from None

    def write(self, value: Any) -> str | None:
        return toml_value(-1.0) if value is None else self.inner.write(value)


@dataclass(frozen=True)
class TableList(Rule):
    """A list of inline tables, each with exactly the keys of `rules` (all required), read into `cls`."""

    cls: type
    rules: tuple[tuple[str, Rule], ...]

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        items = d.get(key, list(default))
        names = [n for n, _ in self.rules]
        if not isinstance(items, list):
            raise MissionError(f"{path}.{key}: must be a list of tables {{{', '.join(names)}}}, got {items!r}")
        out = []
        for i, item in enumerate(items):
            where = f"{path}.{key}[{i}]"
            if not isinstance(item, dict):
                raise MissionError(f"{where}: must be a table {{{', '.join(names)}}}, got {item!r}")
            unknown = sorted(set(item) - set(names), key=str)
            if unknown:
                raise MissionError(f"{where}.{_quoted(unknown[0])}: unknown key (allowed: {', '.join(names)})")
            for n in names:
                if n not in item:
                    raise MissionError(f"{where}.{n}: missing")
            out.append(self.cls(**{n: rule.read(item, n, where, None) for n, rule in self.rules}))
        return tuple(out)

    def write(self, value: Any) -> str | None:
        return "[" + ", ".join("{" + ", ".join(f"{n} = {rule.write(getattr(item, n))}" for n, rule in self.rules)
                               + "}" for item in value) + "]"


@dataclass(frozen=True)
class UtcInstant(Rule):
    """An absolute UTC instant, kept as integer milliseconds since the Unix epoch (None when absent): a TOML
    offset date-time (`2026-01-01T00:00:02Z`) or the same as an RFC 3339 string; a local time without an offset is
    refused (it names no instant). Written back as a TOML date-time in UTC, to the millisecond."""

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        if key not in d:
            return default
        v = d[key]
        if isinstance(v, str):
            try:
                v = datetime.fromisoformat(v)
            except ValueError:
                raise MissionError(f"{path}.{key}: must be a UTC date-time like 2026-01-01T00:00:02Z, "
                                   f"got {d[key]!r}") from None
        if not isinstance(v, datetime) or v.tzinfo is None:
            raise MissionError(f"{path}.{key}: must be a date-time with a UTC offset (e.g. 2026-01-01T00:00:02Z), "
                               f"got {d[key]!r}")
        return round(v.timestamp() * 1000)

    def write(self, value: Any) -> str | None:
        if value is None:
            return None
        return datetime.fromtimestamp(value / 1000, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


@dataclass(frozen=True)
class Optional(Rule):
    """`inner`'s value, or None when the key is absent (then nothing is written)."""

    inner: Rule

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        return self.inner.read(d, key, path, None) if key in d else None

    def write(self, value: Any) -> str | None:
        return None if value is None else self.inner.write(value)


@dataclass(frozen=True)
class SubTable(Rule):
    """A table of its own inside a table (`[airframe.rotors]`, or `rotors = {...}` inline), read into `cls`: the
    keys of `rules`, each optional (the dataclass's default), checked by its rule; written inline, every key."""

    cls: type
    rules: tuple[tuple[str, Rule], ...]

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        if key not in d:
            return default
        sub, where = d[key], f"{path}.{key}"
        names = [n for n, _ in self.rules]
        if not isinstance(sub, dict):
            raise MissionError(f"{where}: must be a table of {', '.join(names)}, got {sub!r}")
        unknown = sorted(set(sub) - set(names), key=str)
        if unknown:
            raise MissionError(f"{where}.{_quoted(unknown[0])}: unknown key (allowed: {', '.join(names)})")
        base = self.cls()
        return self.cls(**{n: rule.read(sub, n, where, getattr(base, n)) for n, rule in self.rules})

    def write(self, value: Any) -> str | None:
        return "{" + ", ".join(f"{n} = {rule.write(getattr(value, n))}" for n, rule in self.rules) + "}"


@dataclass(frozen=True)
class Params(Rule):
    """A table of named parameters (`[inner_loop.px4] MC_ROLL_P = 6.5`), each one of `rules` (an unknown name is one
    line naming it and `who`'s parameter list): a tuple of (name, float) in `rules`' order, () when absent;
    written inline, not at all when empty."""

    rules: tuple[tuple[str, Rule], ...]
    who: str
    refused: tuple[tuple[str, str], ...] = ()  # (name, why): a parameter of theirs not set here

    def read(self, d: dict, key: str, path: str, default: Any) -> Any:
        if key not in d:
            return default
        sub, where = d[key], f"{path}.{key}"
        if not isinstance(sub, dict):
            raise MissionError(f"{where}: must be a table of {self.who} parameters by name, got {sub!r}")
        rules = dict(self.rules)
        why = dict(self.refused)
        for name in sub:
            if name in why:
                raise MissionError(f"{where}.{_quoted(name)}: {why[name]}")
            if name not in rules:
                raise MissionError(f"{where}.{_quoted(name)}: not a {self.who} inner-loop parameter (known: "
                                   f"{', '.join(n for n, _ in self.rules)})")
        return tuple((n, float(rules[n].read(sub, n, where, None))) for n, _ in self.rules if n in sub)

    def write(self, value: Any) -> str | None:
        if not value:
            return None
        rules = dict(self.rules)
        return "{" + ", ".join(f"{n} = {toml_value(int(v) if isinstance(rules[n], Int) else float(v))}"
                               for n, v in value) + "}"


def toml_key(table: str | None, rule: Rule | None = None, name: str | None = None, **kw: Any) -> Any:
    """A dataclass field declared as TOML key `name` (default: the field's name) of `table` read by `rule`; a
    field with a dataclass value and no rule is the whole `table`."""
    return field(metadata={"table": table, "rule": rule, "name": name}, **kw)

"""Validation of settings, one rule per field, written on the settings dataclass itself.

Every stage config (`MCLConfig`, `MapperConfig`, `PerceptionConfig`, `SSRConfig`, ...) checks its fields in
`__post_init__` with `check_fields`, so the same rule holds whether a value comes from the code, a TOML
profile or a command-line flag: a number must be of its kind (an integer is not 2.5 and never a bool),
finite and in range; a string one of its choices. An error names the field (`UsageError.param`); the CLI
shows it as the flag the user typed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .errors import UsageError


@dataclass(frozen=True)
class Rule:
    """What a field's value must be. kind: int, float, bool or str; [lo, hi] inclusive (None: unbounded);
    choices for strings; optional: None is allowed."""

    kind: type
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    optional: bool = False

    def describe(self) -> str:
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "one of " + ", ".join(map(str, self.choices)) if self.choices else "a string"
        what = "an integer" if self.kind is int else "a finite number"
        if self.lo is not None and self.hi is not None:
            return f"{what} in [{self.lo:g}, {self.hi:g}]"
        if self.lo is not None:
            return f"{what} >= {self.lo:g}"
        if self.hi is not None:
            return f"{what} <= {self.hi:g}"
        return what


def check_value(name: str, value, rule: Rule):
    """`value` checked against `rule` and coerced to its kind (an integral float to int, an int to float)."""
    if value is None and rule.optional:
        return None
    bad = UsageError(f"expected {rule.describe()}, got {value!r}", param=name)
    if rule.kind is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if rule.kind is str:
        if not isinstance(value, str) or (rule.choices is not None and value not in rule.choices):
            raise bad
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise bad
    if rule.kind is int:
        if isinstance(value, float):
            if not value.is_integer():
                raise bad
            value = int(value)
    else:
        value = float(value)
    if (rule.lo is not None and value < rule.lo) or (rule.hi is not None and value > rule.hi):
        raise bad
    return value


def check_fields(obj, rules: dict[str, Rule]) -> None:
    """Check (and coerce in place) the fields of a frozen dataclass instance named in `rules`."""
    for name, rule in rules.items():
        v = check_value(name, getattr(obj, name), rule)
        if v is not getattr(obj, name):
            object.__setattr__(obj, name, v)


def override(obj, table: dict, where: str):
    """A copy of the (nested) settings dataclass `obj` with the values of `table` (a parsed TOML table) applied;
    unknown keys are named. Each value is checked by the dataclass's own rules (its __post_init__)."""
    if not isinstance(table, dict):
        raise UsageError(f"{where}: expected a table, got {table!r}")
    fields = {f.name for f in dataclasses.fields(obj) if f.name != "kind"}
    changes = {}
    for key, value in table.items():
        if key not in fields:
            raise UsageError(f"{where}: unknown setting {key!r} (known: {', '.join(sorted(fields))})")
        current = getattr(obj, key)
        changes[key] = override(current, value, f"{where}.{key}") if dataclasses.is_dataclass(current) else value
    try:
        return dataclasses.replace(obj, **changes)
    except UsageError as e:
        raise UsageError(f"{where}.{e.param}: {e.message}" if e.param else f"{where}: {e}") from None

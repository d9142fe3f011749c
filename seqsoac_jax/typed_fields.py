"""One type check for every config field, the agent's and the envs' alike.

Overrides reach the configs as Python literals parsed from the command line, so `buffer_size=1e5`,
`gamma='0.9'` or `latch=false` would otherwise pass construction and fail deep inside jit (or,
for a string where a bool belongs, silently count as true). `checked` refuses them by the field's
name; an integer given for a float field becomes that float, so a config (and a run's record of
its overrides) holds one value for it, and a numpy scalar becomes the Python number it is.
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import Any


def _is_int(x: Any) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def _is_num(x: Any) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def _is_num_or_tuple(x: Any) -> bool:
    return _is_num(x) or (isinstance(x, tuple) and all(map(_is_num, x)))


def _per_option(x: Any) -> float | tuple[float, ...]:
    return tuple(map(float, x)) if isinstance(x, tuple) else float(x)


# annotation -> (test, what the field must be, the value a passing one is stored as: Python's own
# int and float, so that a numpy scalar from a sweep is stored, and written to JSON, as a number)
_KINDS = {
    "bool": (lambda x: isinstance(x, bool), "a boolean", bool),
    "int": (_is_int, "an integer", int),
    "float": (_is_num, "a number", float),
    "str": (lambda x: isinstance(x, str), "a string", str),
    "tuple[int, ...]": (
        lambda x: isinstance(x, tuple) and all(map(_is_int, x)),
        "a tuple of integers",
        lambda x: tuple(map(int, x)),
    ),
    # `seqsoac_jax.config.PerOption`: one value for every option, or one per option.
    "PerOption": (_is_num_or_tuple, "a number or a tuple of numbers (one per option)", _per_option),
}


def checked(label: str, field: dataclasses.Field, value: Any) -> Any:
    """`value` for `field` (annotated as one of `_KINDS`, optionally `| None`) as a Python int,
    float, tuple of them, bool or str; a ValueError naming `label` ("AgentConfig.gamma", "Door
    setting latch") for a value of another type. Fields of other annotations are not checked."""
    spec = field.type if isinstance(field.type, str) else getattr(field.type, "__name__", "")
    names = [n.strip() for n in str(spec).split("|")]
    optional = "None" in names
    names = [n for n in names if n != "None"]
    if len(names) != 1 or names[0] not in _KINDS:
        return value
    if value is None and optional:
        return value
    test, kind, convert = _KINDS[names[0]]
    if not test(value):
        raise ValueError(f"{label} must be {kind}{' or None' if optional else ''}, got {value!r}")
    return convert(value)

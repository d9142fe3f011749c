"""One type check for every config field, the agent's and the envs' alike.

Overrides reach the configs as Python literals parsed from the command line, so `buffer_size=1e5`,
`gamma='0.9'` or `latch=false` would otherwise pass construction and fail deep inside jit (or,
for a string where a bool belongs, silently count as true). `checked` refuses them by the field's
name; an integer given for a float field becomes that float, so a config (and a run's record of
its overrides) holds one value for it.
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


# annotation -> (test, what the field must be, conversion of a value that passes)
_KINDS = {
    "bool": (lambda x: isinstance(x, bool), "a boolean", None),
    "int": (_is_int, "an integer", None),
    "float": (_is_num, "a number", float),
    "str": (lambda x: isinstance(x, str), "a string", None),
    "tuple[int, ...]": (
        lambda x: isinstance(x, tuple) and all(map(_is_int, x)),
        "a tuple of integers",
        None,
    ),
    # `seqsoac_jax.config.PerOption`: one value for every option, or one per option.
    "PerOption": (_is_num_or_tuple, "a number or a tuple of numbers (one per option)", None),
}


def checked(label: str, field: dataclasses.Field, value: Any) -> Any:
    """`value` for `field` (annotated as one of `_KINDS`, optionally `| None`), converted where
    the field is a float; a ValueError naming `label` ("AgentConfig.gamma", "Door setting latch")
    for a value of another type. A field of an annotation not known here is not checked."""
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
    return convert(value) if convert else value

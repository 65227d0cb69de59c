"""Python's arguments, checked once for every public entry point (`MPPI`, `Planner`,
`Task`, `make`, `collect`, `train`, `evaluate`, `run_episode`, the seeds of `reset`),
before anything reaches the Rust side or JSON.

The rules (docs/python.md, "Arguments"):

- A number is an `int`, a `float`, a numpy scalar (`np.integer`, `np.floating`), a
  0-d array (or anything numpy turns into one, a 0-d tensor say) of those, or another
  `numbers.Real`. It must be finite, and within float32's range where the engine takes
  float32 (every setting of the planner).
- An integer (a count, a seed) is an `int`, an `np.integer`, a 0-d integer array, or
  anything with `__index__`. A float is never an integer, not even 2.0: a count given as
  a float is a `TypeError`, as `range(2.0)` is. A count is at least 1 unless said
  otherwise, a seed at least 0, and both at most 2**64 - 1 (Rust's u64 and usize).
- A bool is never a number, and a flag is a bool (`True`, `False`, `np.bool_`), never a
  number or a string.
- A list of integers is a list, a tuple, a range or a 1-d array of integers.

The wrong kind is a `TypeError`, the right kind out of range (a negative count, NaN, a
seed of 2**64) a `ValueError`; both start with the Python argument's name, e.g.
"maps: expected a positive integer, got True (bool)".
"""

from __future__ import annotations

import json
import numbers
import operator
import os
from typing import Any, Callable

import numpy as np

__all__ = [
    "U64_MAX", "integer", "count", "seed", "optional", "integers", "number", "floats",
    "flag", "text", "path", "plain", "settings", "dumps", "array",
]

U64_MAX = 2**64 - 1
"""The largest integer the Rust side takes (u64, usize on 64-bit)."""

_F32_MAX = float(np.finfo(np.float32).max)


def _got(value: Any) -> str:
    """`value` as an error shows it: its repr (cut short) and its type."""
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def _scalar(value: Any) -> Any:
    """A 0-d array (or an object numpy turns into one: `__array__`) as its numpy scalar;
    anything else as it is. A bigger array stays an array (and is refused by the
    caller)."""
    if isinstance(value, np.ndarray) or (hasattr(value, "__array__")
                                         and not isinstance(value, np.generic)):
        try:
            a = np.asarray(value)
        except Exception:  # noqa: BLE001 - an object whose __array__ fails is not a number
            return value
        if a.ndim == 0:
            return a[()]
    return value


def _is_bool(value: Any) -> bool:
    return isinstance(value, (bool, np.bool_))


def _integer_kind(minimum: int, maximum: int) -> str:
    what = {0: "a non-negative integer", 1: "a positive integer"}.get(
        minimum, f"an integer >= {minimum}")
    if maximum < U64_MAX:
        what += f" of at most {maximum}"
    return what


def integer(value: Any, name: str, *, minimum: int = 0, maximum: int = U64_MAX) -> int:
    """`value` as an int in [`minimum`, `maximum`]: an int, an np.integer, a 0-d integer
    array, anything with `__index__`; not a bool, not a float (2.0 neither)."""
    what = _integer_kind(minimum, maximum)
    v = _scalar(value)
    if _is_bool(v) or isinstance(v, (float, np.floating, np.ndarray, str, bytes)):
        raise TypeError(f"{name}: expected {what}, got {_got(value)}")
    try:
        n = operator.index(v)
    except TypeError:
        raise TypeError(f"{name}: expected {what}, got {_got(value)}") from None
    if n < minimum:
        raise ValueError(f"{name}: expected {what}, got {n}")
    if n > maximum:
        limit = "2**64 - 1 (the largest the engine takes)" if maximum == U64_MAX else str(maximum)
        raise ValueError(f"{name}: expected {what} of at most {limit}, got {n}")
    return n


def count(value: Any, name: str) -> int:
    """A count: an integer of at least 1."""
    return integer(value, name, minimum=1)


def seed(value: Any, name: str = "seed") -> int:
    """A seed: an integer in [0, 2**64 - 1]."""
    return integer(value, name, minimum=0)


def optional(check: Callable[..., Any], value: Any, name: str, **options: Any) -> Any:
    """None, or `value` as `check` takes it."""
    return None if value is None else check(value, name, **options)


def integers(values: Any, name: str, *, minimum: int = 1, empty: bool = True) -> list[int]:
    """A list of integers (each as `integer` takes it, named `name[i]`): a list, a tuple,
    a range or a 1-d array; at least one unless `empty`."""
    if isinstance(values, np.ndarray):
        if values.ndim != 1:
            raise TypeError(f"{name}: expected a list of integers, got an array of shape "
                            f"{values.shape}")
        items = list(values)
    elif isinstance(values, (list, tuple, range)):
        items = list(values)
    else:
        raise TypeError(f"{name}: expected a list of integers, got {_got(values)}")
    if not items and not empty:
        raise ValueError(f"{name}: expected at least one integer, got an empty list")
    return [integer(v, f"{name}[{i}]", minimum=minimum) for i, v in enumerate(items)]


def number(value: Any, name: str, *, positive: bool = False, minimum: float | None = None,
           nonzero: bool = False, float32: bool = True) -> float:
    """`value` as a finite float: an int, a float, a numpy scalar, a 0-d array, another
    numbers.Real; not a bool. `positive`: > 0; `minimum`: >= it; `nonzero`: not 0;
    `float32`: within float32's range (the engine computes in float32)."""
    what = "a finite number"
    if positive:
        what += " > 0"
    elif minimum is not None:
        what += f" >= {minimum:g}"
    elif nonzero:
        what += " other than 0"
    v = _scalar(value)
    if _is_bool(v) or not isinstance(v, numbers.Real):
        raise TypeError(f"{name}: expected {what}, got {_got(value)}")
    try:
        x = float(v)
    except OverflowError:  # an int too large for a float
        raise ValueError(f"{name}: expected {what}, got {v}") from None
    if x != x or x in (float("inf"), float("-inf")):
        raise ValueError(f"{name}: expected {what}, got {x}")
    if float32 and abs(x) > _F32_MAX:
        raise ValueError(f"{name}: expected {what} within float32's range (the engine's), "
                         f"got {x}")
    if (positive and not x > 0) or (minimum is not None and x < minimum) or (nonzero and x == 0):
        raise ValueError(f"{name}: expected {what}, got {x}")
    return x


def floats(values: Any, name: str, *, positive: bool = False) -> list[float]:
    """A scalar or a 1-d sequence of numbers (each as `number` takes it, named
    `name[i]`) as a list of floats."""
    v = _scalar(values)
    if isinstance(v, (str, bytes, dict)) or _is_bool(v):
        raise TypeError(f"{name}: expected a number or a list of numbers, got {_got(values)}")
    if isinstance(v, numbers.Real):
        return [number(v, name, positive=positive)]
    if isinstance(v, np.ndarray):
        if v.ndim != 1:
            raise ValueError(f"{name}: expected a number or a list of numbers, got an array "
                             f"of shape {v.shape}")
        items = list(v)
    elif isinstance(v, (list, tuple)):
        items = list(v)
    else:
        raise TypeError(f"{name}: expected a number or a list of numbers, got {_got(values)}")
    return [number(x, f"{name}[{i}]", positive=positive) for i, x in enumerate(items)]


def flag(value: Any, name: str) -> bool:
    """A bool (`True`, `False`, `np.bool_`, a 0-d bool array): not 0 or 1, not a string."""
    v = _scalar(value)
    if not _is_bool(v):
        raise TypeError(f"{name}: expected True or False, got {_got(value)}")
    return bool(v)


def text(value: Any, name: str, choices: tuple[str, ...] | None = None) -> str:
    """A str (one of `choices` when given)."""
    if not isinstance(value, str):
        raise TypeError(f"{name}: expected a string, got {_got(value)}")
    if choices is not None and value not in choices:
        raise ValueError(f"{name}: expected one of {', '.join(map(repr, choices))}, "
                         f"got {value!r}")
    return value


def paths(value: Any, name: str) -> list[str]:
    """One path or a list of them (each as `path` takes it, named `name[i]`), as a list
    of at least one."""
    if isinstance(value, (list, tuple)):
        if not value:
            raise ValueError(f"{name}: expected at least one path, got an empty list")
        return [path(v, f"{name}[{i}]") for i, v in enumerate(value)]
    return [path(value, name)]


def path(value: Any, name: str) -> str:
    """A path: a str or an os.PathLike (pathlib.Path), as a str."""
    if isinstance(value, (str, os.PathLike)):
        p = os.fspath(value)
        if isinstance(p, str):
            if "\0" in p:
                raise ValueError(f"{name}: a path cannot hold a NUL character, got {p!r}")
            return p
    raise TypeError(f"{name}: expected a path (a str or a pathlib.Path), got {_got(value)}")


def plain(value: Any, name: str) -> Any:
    """`value` as plain JSON data (None, bool, int, float, str, lists, dicts), numpy
    scalars and arrays converted, every float finite; the wrong kind a TypeError and NaN
    or infinity a ValueError naming `name` (`name[i]`, `name.key` inside)."""
    v = _scalar(value)
    if v is None or isinstance(v, str):
        return v
    if _is_bool(v):
        return bool(v)
    if isinstance(v, (numbers.Integral, np.integer)):
        return integer(v, name, minimum=-(2**63))
    if isinstance(v, numbers.Real):
        return number(v, name, float32=False)
    if isinstance(v, np.ndarray):
        return [plain(x, f"{name}[{i}]") for i, x in enumerate(v)]
    if isinstance(v, (list, tuple)):
        return [plain(x, f"{name}[{i}]") for i, x in enumerate(v)]
    if isinstance(v, dict):
        out = {}
        for key, x in v.items():
            if not isinstance(key, str):
                raise TypeError(f"{name}: expected string keys, got {_got(key)}")
            out[key] = plain(x, f"{name}.{key}")
        return out
    raise TypeError(f"{name}: expected a number, a bool, a string, a list or a dict, got "
                    f"{_got(value)}")


def _smoothing(value: Any, name: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise TypeError(f"{name}: expected a dict (enabled, window, order), got {_got(value)}")
    fields = {"enabled": flag, "window": count,
              "order": lambda v, n: integer(v, n, minimum=0)}
    return {key: fields[key](x, f"{name}.{key}") if key in fields else plain(x, f"{name}.{key}")
            for key, x in value.items()}


# The engine's MppiConfig, field by field (crates/tmppi/src/config.rs): the kind each
# takes. Ranges beyond the kind's (exploration <= 1, an odd smoothing window, at most
# 1024 threads, ...) are the engine's own check, which names the field too; a name not
# here is passed on as plain data, and the engine refuses an unknown one by name.
_MPPI_FIELDS: dict[str, Callable[[Any, str], Any]] = {
    "samples": count,
    "horizon": count,
    "temperature": lambda v, n: number(v, n, positive=True),
    "noise_sigma": lambda v, n: floats(v, n, positive=True),
    "exploration": number,
    "warm_start": text,
    "control_cost": flag,
    "noise_abs_cost": flag,
    "sample_null_action": flag,
    "smoothing": _smoothing,
    "iterations": count,
    "chunk_size": count,
    "u_init": floats,
    "threads": lambda v, n: optional(count, v, n),
    "record_rollouts": flag,
    "vector_unit": text,
}


def settings(values: dict[str, Any]) -> dict[str, Any]:
    """Settings of the engine's MPPI by field name (a planner's `**config`, or named
    arguments that are fields), each checked for its field's kind and named by it."""
    return {key: _MPPI_FIELDS[key](v, key) if key in _MPPI_FIELDS else plain(v, key)
            for key, v in values.items()}


def dumps(values: dict[str, Any]) -> str:
    """Settings by name as JSON text for the Rust side, `plain` first (numpy values
    converted, NaN and infinity refused, each named by its key): what reaches serde is
    always valid JSON."""
    return json.dumps({key: plain(v, key) for key, v in values.items()}, allow_nan=False)


def array(value: Any, name: str) -> np.ndarray:
    """`value` as a float64 array of numbers (NaN and infinity left to the caller, which
    knows whether a bound may be infinite): a bool array, strings or objects are a
    TypeError naming `name`."""
    try:
        a = np.asarray(value)
    except Exception as e:  # noqa: BLE001 - ragged lists and the like
        raise TypeError(f"{name}: expected an array of numbers, got {_got(value)} ({e})") from None
    if a.dtype.kind not in "iuf":
        raise TypeError(f"{name}: expected an array of numbers, got {_got(value)} of dtype "
                        f"{a.dtype}")
    return a.astype(np.float64)

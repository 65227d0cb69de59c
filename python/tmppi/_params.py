"""Named parameters and the functions that take them, shared by `tmppi.MPPI` and
`tmppi.Task`: which parameters a function takes as keyword arguments, which form of
terminal cost it is, and a parameter's value checked as a read-only float32 array.

(The same code as `mppi.py`'s private helpers of the same names, from which it was
copied; `mppi.py` may import these instead.)"""

from __future__ import annotations

import inspect
from typing import Any, Callable

import numpy as np

__all__ = ["signature", "takes_trajectory", "keywords", "parameter_values", "parameter"]

_POSITIONAL = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)


def signature(function: Callable) -> inspect.Signature | None:
    """The function's signature, or None for a builtin or an object without one."""
    try:
        return inspect.signature(function)
    except (TypeError, ValueError):
        return None


def takes_trajectory(function: Callable, params: dict[str, Any]) -> bool:
    """Whether a terminal cost is pytorch_mppi's `terminal_state_cost(states, actions)`:
    two or more positional parameters without a default, the parameters' names aside
    (else it is tmppi's `terminal_state_cost(x)`)."""
    sig = signature(function)
    if sig is None:
        return False
    required = [p for p in sig.parameters.values()
                if p.kind in _POSITIONAL and p.default is p.empty and p.name not in params]
    return len(required) >= 2


def keywords(function: Callable | None, params: dict[str, Any], taken: int, what: str) -> list[str]:
    """The parameters `function` takes as keyword arguments: those it names (all of
    them with **kwargs); a parameter named as one of its first `taken` positional
    arguments is an error."""
    sig = None if function is None or not params else signature(function)
    if sig is None:
        return []
    ps = sig.parameters
    if any(p.kind is p.VAR_KEYWORD for p in ps.values()):
        names = list(params)
    else:
        names = [n for n in params if n in ps and ps[n].kind is not inspect.Parameter.POSITIONAL_ONLY
                 and ps[n].kind is not inspect.Parameter.VAR_POSITIONAL]
    positional = [p.name for p in ps.values() if p.kind in _POSITIONAL][:taken]
    for n in names:
        if n in positional:
            raise ValueError(f"the parameter {n!r} is also {what}'s argument "
                             f"{positional.index(n) + 1}; give it another name")
    return names


def parameter_values(params: Any, what: str = "params") -> dict[str, np.ndarray]:
    """The parameters as read-only float32 arrays (scalars, vectors or tables), checked;
    `what` names where they came from in the errors."""
    if params is None:
        return {}
    if not isinstance(params, dict):
        raise TypeError(f"{what} must be a dict of names to arrays, not {type(params).__name__}")
    values = {}
    for name, value in params.items():
        if not (isinstance(name, str) and name.isidentifier()):
            raise ValueError(f"{what}: a parameter's name must be a Python identifier, not {name!r}")
        values[name] = parameter(name, value, None)
    return values


def parameter(name: str, value: Any, shape: tuple[int, ...] | None) -> np.ndarray:
    """One parameter as a read-only float32 array: a scalar, a vector or a table (N, j),
    finite, of `shape` when one is given."""
    a = np.array(value, dtype=np.float32)
    if shape is not None and a.shape != shape:
        raise ValueError(f"the parameter {name!r} has shape {shape}, not {a.shape}: its "
                         "program was traced for that shape")
    if a.ndim > 2 or a.size == 0:
        raise ValueError(f"the parameter {name!r} must be a scalar, a vector or a table (N, j), "
                         f"not shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"the parameter {name!r} has a non-finite entry: {a}")
    a.setflags(write=False)
    return a

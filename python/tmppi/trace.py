"""Tracing numpy models into programs the planner's lane kernels run.

`trace_model` calls the user's batched `dynamics(x, u)`, `running_cost(x, u)` and
`terminal_state_cost(x)` once, with symbolic arrays in place of x and u. A symbolic
array of shape (K, j) is j columns, each a register of the program: what one sample
computes. numpy's operators, ufuncs (`__array_ufunc__`) and functions
(`__array_function__`) on them record operations instead of computing, so unmodified
numpy code is traced. What cannot be traced (Python branching on a value, a function
the tracer does not know, writing into an input, indexing the batch axis) raises
`TraceError`, naming the function, the operation and the line.
"""

from __future__ import annotations

import math
import os
import traceback
from typing import Any, Callable

import numpy as np

__all__ = ["TraceError", "fma", "trace_model"]

_HERE = os.path.dirname(os.path.abspath(__file__))


class TraceError(TypeError):
    """A model the tracer cannot turn into a program; the message says where and why."""


class _Program:
    """The operations recorded so far (register i is operation i), with constants
    shared."""

    def __init__(self, function: Callable) -> None:
        self.function = function
        self.ops: list[Any] = []
        self.constants: dict[int, int] = {}

    def fail(self, what: str) -> TraceError:
        name = getattr(self.function, "__qualname__", repr(self.function))
        line = ""
        for frame in reversed(traceback.extract_stack()[:-1]):
            if not os.path.abspath(frame.filename).startswith(_HERE):
                line = f" (line {frame.lineno} of {os.path.basename(frame.filename)}: {frame.line})"
                break
        return TraceError(f"cannot trace {name}: {what}{line}")

    def emit(self, op: Any) -> int:
        self.ops.append(op)
        return len(self.ops) - 1

    def const(self, value: float) -> int:
        v = np.float32(value)
        if not np.isfinite(v):
            raise self.fail(f"the constant {value} is not finite")
        key = int(v.view(np.uint32))
        if key not in self.constants:
            self.constants[key] = self.emit({"const": float(v)})
        return self.constants[key]


# Binary and unary ufuncs with an operation of their own.
_BINARY = {
    np.add: "add", np.subtract: "sub", np.multiply: "mul", np.true_divide: "div",
    np.minimum: "min", np.maximum: "max", np.fmin: "min", np.fmax: "max",
    np.less: "lt", np.less_equal: "le", np.greater: "gt", np.greater_equal: "ge",
    np.logical_and: "and", np.logical_or: "or", np.arctan2: "atan2",
    # `&`, `|` and `~` of numpy code are on booleans (comparisons' results).
    np.bitwise_and: "and", np.bitwise_or: "or",
}
_UNARY = {
    np.negative: "neg", np.absolute: "abs", np.sqrt: "sqrt", np.floor: "floor",
    np.sin: "sin", np.cos: "cos", np.tan: "tan", np.exp: "exp", np.log: "ln",
    np.tanh: "tanh", np.logical_not: "not", np.invert: "not",
}
# Folded at trace time when every operand is a constant (the same float32 rounding as
# the planner's; the others, computed by polynomials in the planner, are not folded).
_FOLD = {"add": np.add, "sub": np.subtract, "mul": np.multiply, "div": np.true_divide,
         "neg": np.negative, "abs": np.absolute, "min": np.minimum, "max": np.maximum}


class Traced(np.lib.mixins.NDArrayOperatorsMixin):
    """A symbolic float32 array of shape (K,) or (K, j): a register per column; or, with
    `scalar`, one value for every sample (the horizon step t), shape ()."""

    __array_priority__ = 1000

    def __init__(self, program: _Program, columns: list[int], matrix: bool, k: int,
                 writable: bool = True, scalar: bool = False) -> None:
        self.program, self.columns, self.matrix, self.k = program, columns, matrix, k
        self.writable, self.scalar = writable, scalar

    # -- what numpy code asks of an array ------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        if self.scalar:
            return ()
        return (self.k, len(self.columns)) if self.matrix else (self.k,)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    dtype = np.dtype(np.float32)

    def __len__(self) -> int:
        return self.k

    def __bool__(self) -> bool:
        raise self.program.fail("Python branches on a traced value (if, while, and, or); "
                                "use np.where")

    def __array__(self, *args: Any, **kwargs: Any) -> np.ndarray:
        raise self.program.fail("a traced array was turned into a concrete one "
                                "(np.asarray, float(), a function outside numpy)")

    def __iter__(self):
        raise self.program.fail("iterating over the batch axis")

    def __setitem__(self, index: Any, value: Any) -> None:
        if not self.writable:
            raise self.program.fail("writing into an input (x or u); compute a new array")
        cols = self._column_index(index)
        p = self.program
        if isinstance(value, Traced):
            if value.shape not in ((self.k,), (self.k, len(cols))) or (
                    not value.matrix and len(cols) != 1):
                raise p.fail(f"assigning shape {value.shape} to {len(cols)} columns")
            values = value.columns
        else:
            a = np.broadcast_to(np.asarray(value, dtype=np.float64), (len(cols),))
            values = [p.const(float(v)) for v in a]
        for c, v in zip(cols, values):
            self.columns[c] = v

    def _column_index(self, index: Any) -> list[int]:
        """The columns an index `[:, i]`, `[:, i:j]`, `[..., i]` or `[:, [i, j]]` selects."""
        if not isinstance(index, tuple):
            index = (index,)
        if len(index) == 1 and index[0] is Ellipsis:
            return list(range(len(self.columns)))
        if not self.matrix or len(index) != 2 or index[0] not in (slice(None), Ellipsis):
            raise self.program.fail(f"indexing {index!r}: only the state/control axis "
                                    "(x[:, i], x[:, i:j], x[..., i]) can be indexed")
        cols = range(len(self.columns))
        i = index[1]
        if isinstance(i, (int, np.integer)):
            return [cols[int(i)]]
        if isinstance(i, slice):
            return list(cols[i])
        if isinstance(i, (list, tuple, np.ndarray)):
            return [cols[int(j)] for j in i]
        raise self.program.fail(f"indexing with {i!r}")

    def __getitem__(self, index: Any) -> Traced:
        if isinstance(index, tuple) and len(index) == 2 and index[1] is None and not self.matrix:
            return Traced(self.program, list(self.columns), True, self.k)  # c[:, None]
        if not self.matrix and index in (slice(None), Ellipsis):
            return self
        cols = self._column_index(index)
        one = isinstance(index, tuple) and isinstance(index[-1], (int, np.integer))
        return Traced(self.program, [self.columns[c] for c in cols], not one, self.k)

    @property
    def T(self) -> Any:
        raise self.program.fail("transposing (x.T): index the columns instead (x[:, i])")

    def reshape(self, *shape: Any) -> Traced:
        shape = shape[0] if len(shape) == 1 and isinstance(shape[0], tuple) else shape
        width = len(self.columns)
        if shape in ((-1,), (self.k,)) and width == 1:
            return Traced(self.program, list(self.columns), False, self.k)
        if shape in ((-1, width), (self.k, width)):
            return Traced(self.program, list(self.columns), True, self.k)
        raise self.program.fail(f"reshape to {shape}: only the batch axis can be reshaped")

    def copy(self) -> Traced:
        return Traced(self.program, list(self.columns), self.matrix, self.k)

    def astype(self, dtype: Any, **kwargs: Any) -> Traced:
        if np.dtype(dtype).kind != "f":
            raise self.program.fail(f"astype({dtype}): the planner computes in float32")
        return self.copy()

    def sum(self, axis: Any = None, **kwargs: Any) -> Traced:
        return _reduce(self, axis, "sum")

    def mean(self, axis: Any = None, **kwargs: Any) -> Traced:
        return _reduce(self, axis, "mean")

    def clip(self, lo: Any = None, hi: Any = None, **kwargs: Any) -> Traced:
        return _clip(self, lo, hi)

    # -- arithmetic ------------------------------------------------------------------
    def _broadcast(self, operands: list[Any], width: int | None = None) -> tuple[bool, list[list[int]]]:
        """The operands as columns of one width: a traced array's own, a constant's
        (a scalar, or one value per column)."""
        p = self.program
        widths = [len(o.columns) for o in operands if isinstance(o, Traced) and o.matrix]
        matrix = bool(widths) or width is not None
        out_width = width or max(widths, default=1)
        result = []
        for o in operands:
            if isinstance(o, Traced) and o.scalar:
                result.append(o.columns * out_width)
                continue
            if isinstance(o, Traced):
                if o.matrix and len(o.columns) not in (1, out_width):
                    raise p.fail(f"shapes {o.shape} and (K, {out_width}) do not broadcast")
                if not o.matrix and matrix:
                    raise p.fail(f"a (K,) array with a (K, {out_width}) one: numpy would "
                                 "broadcast it along the wrong axis; use c[:, None]")
                cols = o.columns if len(o.columns) == out_width else o.columns * out_width
                result.append(list(cols))
                continue
            a = np.asarray(o, dtype=np.float64)
            if a.ndim == 0:
                result.append([p.const(float(a))] * out_width)
            elif a.ndim == 1 and a.shape[0] == out_width and matrix:
                result.append([p.const(float(v)) for v in a])
            elif a.ndim == 2 and a.shape[1] in (1, out_width) and np.all(a == a[:1]):
                row = np.broadcast_to(a[0], (out_width,))
                result.append([p.const(float(v)) for v in row])
            else:
                raise p.fail(f"a constant array of shape {a.shape} with a traced array of "
                             f"shape {'(K, %d)' % out_width if matrix else '(K,)'}")
        return matrix, result

    def _apply(self, name: str, operands: list[Any]) -> Traced:
        matrix, cols = self._broadcast(operands)
        out = [_op(self.program, name, args) for args in zip(*cols)]
        scalar = all(o.scalar for o in operands if isinstance(o, Traced)) and not any(
            np.ndim(o) for o in operands if not isinstance(o, Traced))
        return Traced(self.program, out, matrix, self.k, scalar=scalar)

    def __array_ufunc__(self, ufunc: np.ufunc, method: str, *inputs: Any, **kwargs: Any) -> Any:
        p = self.program
        if method != "__call__" or kwargs.get("out") is not None:
            raise p.fail(f"np.{ufunc.__name__}.{method}" if method != "__call__"
                         else f"np.{ufunc.__name__}(out=...): writing into an array")
        if ufunc in _BINARY:
            return self._apply(_BINARY[ufunc], list(inputs))
        if ufunc in _UNARY:
            return self._apply(_UNARY[ufunc], list(inputs))
        lowered = _LOWERED.get(ufunc)
        if lowered is not None:
            return lowered(*inputs)
        raise p.fail(f"np.{ufunc.__name__} is not supported by the tracer")

    def __array_function__(self, func: Any, types: Any, args: Any, kwargs: Any) -> Any:
        handler = _FUNCTIONS.get(func)
        if handler is None:
            raise self.program.fail(f"np.{func.__name__} is not supported by the tracer")
        return handler(*args, **kwargs)


def _op(p: _Program, name: str, regs: tuple[int, ...]) -> int:
    consts = [p.ops[r].get("const") if isinstance(p.ops[r], dict) else None for r in regs]
    if name in _FOLD and all(c is not None for c in consts):
        return p.const(float(_FOLD[name](*[np.float32(c) for c in consts])))
    return p.emit({name: regs[0] if len(regs) == 1 else list(regs)})


def _first_traced(values: Any) -> Traced:
    for v in values:
        if isinstance(v, Traced):
            return v
        if isinstance(v, (list, tuple)):
            found = _first_traced(v)
            if found is not None:
                return found
    return None


def _power(base: Any, exponent: Any) -> Traced:
    """base ** exponent: repeated products for small integer exponents (exact, as numpy),
    sqrt for 0.5, otherwise e^(exponent ln base), 1 where the exponent is 0 (numpy's
    0 ** 0), NaN for a negative base (numpy's, for a non-integer exponent)."""
    if not isinstance(exponent, Traced) and np.ndim(exponent) == 0:
        e = float(exponent)
        if e == 0.5:
            return np.sqrt(base)
        if e == int(e) and 1 <= e <= 8:
            result = base
            for _ in range(int(e) - 1):
                result = result * base
            return result
        if e == -1:
            return 1.0 / base
        if e == 0:
            return base * 0.0 + 1.0
    return np.where(exponent == 0, 1.0, np.exp(exponent * np.log(base)))


def _sign(x: Traced) -> Traced:
    return np.where(x > 0, 1.0, np.where(x < 0, -1.0, 0.0))


def _remainder(a: Any, b: Any) -> Traced:
    return a - np.floor(a / b) * b


def _equal(a: Any, b: Any) -> Traced:
    return np.logical_and(np.less_equal(a, b), np.greater_equal(a, b))


_LOWERED = {
    np.power: _power,
    np.square: lambda x: x * x,
    np.sign: _sign,
    np.remainder: _remainder,
    np.floor_divide: lambda a, b: np.floor(a / b),
    np.equal: _equal,
    np.not_equal: lambda a, b: np.logical_not(_equal(a, b)),
    np.positive: lambda x: x,
}


def fma(a: Any, b: Any, c: Any) -> Any:
    """a · b + c rounded once, in float32: a fused multiply-add, as Rust's `mul_add` (numpy
    has none). Traced, the program's `mul_add`; on arrays (the callbacks, a model run
    outside the planner), the same bits: the product is exact in float64, the sum is
    rounded to odd there (TwoSum gives its error), and rounding that to float32 rounds
    a · b + c once."""
    traced = _first_traced([a, b, c])
    if traced is not None:
        return traced._apply("mul_add", [a, b, c])
    a, b, c = (np.asarray(v, dtype=np.float32).astype(np.float64) for v in (a, b, c))
    with np.errstate(invalid="ignore", over="ignore"):
        p = a * b
        s = p + c
        back = s - p
        error = (p - (s - back)) + (c - back)  # s + error = a·b + c exactly
        odd = (s.view(np.int64) & 1) == 1
        s = np.where((error != 0) & ~odd & np.isfinite(error),
                     np.nextafter(s, np.where(error > 0, np.inf, -np.inf)), s)
        return s.astype(np.float32)


_FOLD["mul_add"] = fma


def _where(condition: Any, yes: Any, no: Any) -> Traced:
    t = _first_traced([condition, yes, no])
    return t._apply("select", [condition, yes, no])


def _clip(a: Any, lo: Any = None, hi: Any = None, **kwargs: Any) -> Traced:
    lo = kwargs.pop("a_min", lo)
    hi = kwargs.pop("a_max", hi)
    if lo is not None:
        a = np.maximum(a, lo)
    if hi is not None:
        a = np.minimum(a, hi)
    return a


def _columns_of(values: Any, what: str) -> tuple[Traced, list[int]]:
    t = _first_traced(values)
    cols: list[int] = []
    for v in values:
        if not isinstance(v, Traced):
            if np.ndim(v) != 0:
                raise t.program.fail(f"{what} of a constant array")
            v = Traced(t.program, [t.program.const(float(v))], False, t.k)
        cols.extend(v.columns)
    return t, cols


def _stack(arrays: Any, axis: int = 0, **kwargs: Any) -> Traced:
    t = _first_traced(arrays)
    if axis not in (1, -1) or any(isinstance(a, Traced) and a.matrix for a in arrays):
        raise t.program.fail(f"np.stack(axis={axis}): only (K,) arrays stacked along the "
                             "last axis (axis=1 or -1) become columns")
    t, cols = _columns_of(arrays, "np.stack")
    return Traced(t.program, cols, True, t.k)


def _concatenate(arrays: Any, axis: int = 0, **kwargs: Any) -> Traced:
    t = _first_traced(arrays)
    if axis not in (1, -1) or not all(isinstance(a, Traced) and a.matrix for a in arrays):
        raise t.program.fail(f"np.concatenate(axis={axis}): only (K, j) arrays joined along "
                             "the last axis (axis=1 or -1)")
    t, cols = _columns_of(arrays, "np.concatenate")
    return Traced(t.program, cols, True, t.k)


def _column_stack(arrays: Any) -> Traced:
    t, cols = _columns_of(arrays, "np.column_stack")
    return Traced(t.program, cols, True, t.k)


def _reduce(a: Traced, axis: Any, how: str, **kwargs: Any) -> Traced:
    if not a.matrix or axis not in (1, -1):
        raise a.program.fail(f"np.{how}(axis={axis}): only a sum over the state/control "
                             "axis (axis=1 or -1) can be traced")
    total = a.columns[0]
    for c in a.columns[1:]:
        total = _op(a.program, "add", (total, c))
    out = Traced(a.program, [total], False, a.k)
    return out / float(len(a.columns)) if how == "mean" else out


def _like(a: Traced, fill: float) -> Traced:
    return Traced(a.program, [a.program.const(fill)] * len(a.columns), a.matrix, a.k)


_FUNCTIONS = {
    np.where: _where,
    np.clip: _clip,
    np.stack: _stack,
    np.concatenate: _concatenate,
    np.column_stack: _column_stack,
    np.sum: lambda a, axis=None, **kw: _reduce(a, axis, "sum"),
    np.mean: lambda a, axis=None, **kw: _reduce(a, axis, "mean"),
    np.zeros_like: lambda a, *args, **kw: _like(a, 0.0),
    np.ones_like: lambda a, *args, **kw: _like(a, 1.0),
    np.empty_like: lambda a, *args, **kw: _like(a, 0.0),
    np.copy: lambda a, *args, **kw: a.copy(),
    np.shape: lambda a: a.shape,
    np.ndim: lambda a: a.ndim,
}


def _trace(function: Callable, k: int, inputs: list[tuple[str, int]], step: bool,
           shape: tuple[int, ...], name: str) -> dict[str, Any]:
    """The program of `function` called on symbolic inputs of the given widths (and the
    horizon step, if `step`), and its outputs, checked to have `shape` (with K first)."""
    p = _Program(function)
    args = []
    for kind, width in inputs:
        args.append(Traced(p, [p.emit({kind: i}) for i in range(width)], True, k, writable=False))
    if step:
        args.append(Traced(p, [p.emit("step")], False, k, writable=False, scalar=True))
    try:
        result = function(*args)
    except TraceError:
        raise
    except Exception as e:  # an error of numpy's or the model's own on a traced array
        raise p.fail(f"{type(e).__name__}: {e}") from e
    if not isinstance(result, Traced):
        raise p.fail(f"it returned {type(result).__name__}, not an array computed from its "
                     f"inputs; {name} must return shape {shape}")
    if result.shape != shape:
        raise p.fail(f"it returned shape {result.shape}; {name} must return {shape}")
    return {"ops": p.ops, "outputs": list(result.columns)}


def trace_model(dynamics: Callable, running_cost: Callable, terminal_state_cost: Callable | None,
                nx: int, nu: int, k: int, step_dependent: bool) -> dict[str, Any]:
    """The programs of a model (what `tmppi._tmppi.ModelPlanner` takes), or a
    `TraceError` saying what could not be traced. The model is traced twice: a model
    whose program changes between calls depends on something besides its inputs, which
    a program cannot follow."""
    first = _trace_once(dynamics, running_cost, terminal_state_cost, nx, nu, k, step_dependent)
    second = _trace_once(dynamics, running_cost, terminal_state_cost, nx, nu, k, step_dependent)
    for part in first:
        if first[part] != second[part]:
            function = {"dynamics": dynamics, "stage": running_cost}.get(part, terminal_state_cost)
            raise _Program(function).fail("it computes something else on a second call (it "
                                           "depends on more than its inputs)")
    return first


def _trace_once(dynamics: Callable, running_cost: Callable, terminal_state_cost: Callable | None,
                nx: int, nu: int, k: int, step_dependent: bool) -> dict[str, Any]:
    xu = [("state", nx), ("control", nu)]
    model = {
        "dynamics": _trace(dynamics, k, xu, step_dependent, (k, nx), "dynamics"),
        "stage": _trace(running_cost, k, xu, step_dependent, (k,), "running_cost"),
        "terminal": None,
    }
    if terminal_state_cost is not None:
        model["terminal"] = _trace(terminal_state_cost, k, [("state", nx)], False, (k,),
                                   "terminal_state_cost")
    return model

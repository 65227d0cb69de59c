"""Tracing numpy models into programs the planner's lane kernels run.

`trace_model` calls the user's batched `dynamics(x, u)`, `running_cost(x, u)` and
`terminal_state_cost(x)` once, with symbolic arrays in place of x and u. A symbolic
array of shape (K, j) is j columns, each a register of the program: what one sample
computes. numpy's operators, ufuncs (`__array_ufunc__`) and functions
(`__array_function__`) on them record operations instead of computing, so unmodified
numpy code is traced. What cannot be traced (Python branching on a value, a function
the tracer does not know, writing into an input, indexing the batch axis) raises
`TraceError`, naming the function, the operation and the line.

Named parameters (`tmppi.MPPI(..., params=...)`) are symbolic too, the same for every
sample: a scalar has shape (), a vector (j,) (a register per entry, `Op::Param`), a
table (N, j) gives its rows (`p[i]`, `for row in p`). pytorch_mppi's two-argument
`terminal_state_cost(states, actions)` gets its trajectories (1, K, T, nx) and
(1, K, T, m) as symbolic arrays of which only the last state, `states[..., -1, :]`
(any index of the state axis), can be read: a program of the terminal cost sees that
state alone.
"""

from __future__ import annotations

import math
import os
import traceback
from typing import Any, Callable

import numpy as np

__all__ = ["TraceError", "fma", "trace_model", "trace_state_function"]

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
                 writable: bool = True, scalar: bool = False, row: bool = False,
                 lead: int = 0) -> None:
        self.program, self.columns, self.matrix, self.k = program, columns, matrix, k
        self.writable, self.scalar = writable, scalar
        # `row`: a parameter's vector (j,), the same for every sample. `lead`: a leading
        # axis of 1 before the batch axis (pytorch_mppi's trajectories, (1, K, ...)).
        self.row, self.lead = row, lead

    def _like(self, columns: list[int], writable: bool = True) -> Traced:
        """An array of the same kind (batch, row or scalar; matrix; leading axis)."""
        return Traced(self.program, columns, self.matrix, self.k, writable, self.scalar,
                      self.row, self.lead)

    # -- what numpy code asks of an array ------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        if self.scalar:
            return ()
        if self.row:
            return (len(self.columns),)
        shape = (self.k, len(self.columns)) if self.matrix else (self.k,)
        return (1,) * self.lead + shape

    @property
    def ndim(self) -> int:
        return len(self.shape)

    dtype = np.dtype(np.float32)

    def __len__(self) -> int:
        if self.scalar:
            raise self.program.fail("len() of a scalar")
        return self.shape[0]

    def __bool__(self) -> bool:
        raise self.program.fail("Python branches on a traced value (if, while, and, or); "
                                "use np.where")

    def __array__(self, *args: Any, **kwargs: Any) -> np.ndarray:
        raise self.program.fail("a traced array was turned into a concrete one "
                                "(np.asarray, float(), a function outside numpy)")

    def __iter__(self):
        if self.row:  # a parameter's entries: `gx, gy = goal`
            return iter([self[i] for i in range(len(self.columns))])
        raise self.program.fail("iterating over the batch axis")

    def __setitem__(self, index: Any, value: Any) -> None:
        if not self.writable:
            raise self.program.fail("writing into an input (x, u or a parameter); compute a "
                                    "new array")
        if self.row or self.scalar:
            raise self.program.fail("assigning into an array without the batch axis")
        cols = self._column_index(self._strip_lead(index)[0])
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

    def _strip_lead(self, index: Any) -> tuple[Any, int]:
        """For an array with the leading axis of 1: the index without its entry for that
        axis (`:` keeps the axis, 0 drops it), and the leading axes left."""
        if not self.lead:
            return index, 0
        index = index if isinstance(index, tuple) else (index,)
        if index and index[0] is Ellipsis:
            return index, self.lead
        if len(index) == (3 if self.matrix else 2) and (
                index[0] == slice(None) or (isinstance(index[0], (int, np.integer))
                                            and int(index[0]) in (0, -1))):
            return index[1:], self.lead if isinstance(index[0], slice) else 0
        raise self.program.fail(f"indexing {index!r}: the leading axis of 1 takes : or 0, "
                                "the batch axis :")

    def _row_item(self, index: Any) -> Traced:
        """An entry (a scalar) or entries (a vector) of a parameter's vector."""
        if isinstance(index, tuple) and len(index) == 1:
            index = index[0]
        cols = range(len(self.columns))
        p = self.program
        if isinstance(index, (int, np.integer)):
            return Traced(p, [self.columns[cols[int(index)]]], False, self.k, False, scalar=True)
        if isinstance(index, slice):
            picked = [self.columns[c] for c in cols[index]]
        elif isinstance(index, (list, np.ndarray)):
            picked = [self.columns[cols[int(j)]] for j in index]
        else:
            raise p.fail(f"indexing a parameter's vector with {index!r}")
        return Traced(p, picked, False, self.k, False, row=True)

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
        if self.row:
            return self._row_item(index)
        if self.scalar:
            raise self.program.fail("indexing a scalar")
        index, lead = self._strip_lead(index)
        if isinstance(index, tuple) and len(index) == 1:
            index = index[0]
        if isinstance(index, tuple) and len(index) == 2 and index[1] is None and not self.matrix:
            return Traced(self.program, list(self.columns), True, self.k, lead=lead)  # c[:, None]
        if not self.matrix and isinstance(index, (slice, type(Ellipsis))) and index in (
                slice(None), Ellipsis):
            return Traced(self.program, list(self.columns), False, self.k, lead=lead)
        cols = self._column_index(index)
        one = isinstance(index, tuple) and isinstance(index[-1], (int, np.integer))
        return Traced(self.program, [self.columns[c] for c in cols], not one, self.k, lead=lead)

    @property
    def T(self) -> Any:
        raise self.program.fail("transposing (x.T): index the columns instead (x[:, i])")

    def reshape(self, *shape: Any) -> Traced:
        shape = shape[0] if len(shape) == 1 and isinstance(shape[0], tuple) else shape
        if self.row or self.scalar:
            raise self.program.fail(f"reshape of a parameter to {shape}")
        width = len(self.columns)
        if shape in ((-1,), (self.k,)) and width == 1:
            return Traced(self.program, list(self.columns), False, self.k)
        if shape in ((-1, width), (self.k, width)):
            return Traced(self.program, list(self.columns), True, self.k)
        raise self.program.fail(f"reshape to {shape}: only the batch axis can be reshaped")

    def copy(self) -> Traced:
        return self._like(list(self.columns))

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
    def _broadcast(self, operands: list[Any]) -> tuple[dict[str, Any], list[list[int]]]:
        """The operands as columns of one width: a traced array's own, a parameter's, a
        constant's (a scalar, or one value per column); and the result's kind: with the
        batch axis, (K, j) (`matrix`) or (K,), or without it a parameter's vector (`row`)
        or a scalar, and its leading axes."""
        p = self.program
        traced = [o for o in operands if isinstance(o, Traced)]
        batch = [o for o in traced if not (o.scalar or o.row)]
        matrix = any(o.matrix for o in batch)
        if batch:
            out_width = max([len(o.columns) for o in batch if o.matrix], default=1)
        else:
            out_width = max([len(o.columns) for o in traced if o.row]
                            + [np.shape(o)[0] for o in operands
                               if not isinstance(o, Traced) and np.ndim(o) == 1], default=1)
        row = not batch and (any(o.row for o in traced) or any(
            np.ndim(o) for o in operands if not isinstance(o, Traced)))
        shape = f"(K, {out_width})" if matrix else "(K,)" if batch else f"({out_width},)"
        result = []
        for o in operands:
            if isinstance(o, Traced) and o.scalar:
                result.append(o.columns * out_width)
                continue
            if isinstance(o, Traced):
                if (o.matrix or o.row) and len(o.columns) not in (1, out_width):
                    raise p.fail(f"shapes {o.shape} and {shape} do not broadcast")
                if o.row and batch and not matrix and len(o.columns) != 1:
                    raise p.fail(f"shapes {o.shape} and (K,) do not broadcast")
                if not (o.matrix or o.row) and matrix:
                    raise p.fail(f"a (K,) array with a (K, {out_width}) one: numpy would "
                                 "broadcast it along the wrong axis; use c[:, None]")
                cols = o.columns if len(o.columns) == out_width else o.columns * out_width
                result.append(list(cols))
                continue
            a = np.asarray(o, dtype=np.float64)
            if a.ndim == 0:
                result.append([p.const(float(a))] * out_width)
            elif a.ndim == 1 and a.shape[0] == out_width and (matrix or not batch):
                result.append([p.const(float(v)) for v in a])
            elif a.ndim == 2 and batch and a.shape[1] in (1, out_width) and np.all(a == a[:1]):
                row_values = np.broadcast_to(a[0], (out_width,))
                result.append([p.const(float(v)) for v in row_values])
            else:
                raise p.fail(f"a constant array of shape {a.shape} with a traced array of "
                             f"shape {shape}")
        kind = {"matrix": matrix, "row": row, "scalar": not batch and not row,
                "lead": max((o.lead for o in traced), default=0)}
        return kind, result

    def _apply(self, name: str, operands: list[Any]) -> Traced:
        kind, cols = self._broadcast(operands)
        out = [_op(self.program, name, args) for args in zip(*cols)]
        return Traced(self.program, out, kind["matrix"], self.k, scalar=kind["scalar"],
                      row=kind["row"], lead=kind["lead"])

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
        if isinstance(v, Traced) and v.row:
            raise t.program.fail(f"{what} of a parameter's vector")
        if not isinstance(v, Traced):
            if np.ndim(v) != 0:
                raise t.program.fail(f"{what} of a constant array")
            v = Traced(t.program, [t.program.const(float(v))], False, t.k)
        cols.extend(v.columns)
    return t, cols


def _lead_of(arrays: Any) -> int:
    return max((a.lead for a in arrays if isinstance(a, Traced)), default=0)


def _stack(arrays: Any, axis: int = 0, **kwargs: Any) -> Traced:
    t, lead = _first_traced(arrays), _lead_of(arrays)
    if axis not in (1 + lead, -1) or any(isinstance(a, Traced) and a.matrix for a in arrays):
        raise t.program.fail(f"np.stack(axis={axis}): only (K,) arrays stacked along the "
                             "last axis (axis=1 or -1) become columns")
    t, cols = _columns_of(arrays, "np.stack")
    return Traced(t.program, cols, True, t.k, lead=lead)


def _concatenate(arrays: Any, axis: int = 0, **kwargs: Any) -> Traced:
    t, lead = _first_traced(arrays), _lead_of(arrays)
    if axis not in (1 + lead, -1) or not all(isinstance(a, Traced) and a.matrix
                                             for a in arrays):
        raise t.program.fail(f"np.concatenate(axis={axis}): only (K, j) arrays joined along "
                             "the last axis (axis=1 or -1)")
    t, cols = _columns_of(arrays, "np.concatenate")
    return Traced(t.program, cols, True, t.k, lead=lead)


def _column_stack(arrays: Any) -> Traced:
    t, cols = _columns_of(arrays, "np.column_stack")
    return Traced(t.program, cols, True, t.k)


def _reduce(a: Traced, axis: Any, how: str, **kwargs: Any) -> Traced:
    if a.row and axis in (None, 0, -1):
        scalar = True
    elif not a.matrix or axis not in (1 + a.lead, -1):
        raise a.program.fail(f"np.{how}(axis={axis}): only a sum over the state/control "
                             "axis (axis=1 or -1) can be traced")
    else:
        scalar = False
    total = a.columns[0]
    for c in a.columns[1:]:
        total = _op(a.program, "add", (total, c))
    out = Traced(a.program, [total], False, a.k, scalar=scalar, lead=a.lead)
    return out / float(len(a.columns)) if how == "mean" else out


def _like(a: Traced, fill: float) -> Traced:
    return a._like([a.program.const(fill)] * len(a.columns))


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


class _Symbolic(np.lib.mixins.NDArrayOperatorsMixin):
    """What a symbolic value that is not a `Traced` array does when numpy code uses it
    whole: it says what it is and how it can be used."""

    __array_priority__ = 1000
    dtype = np.dtype(np.float32)

    def __init__(self, program: _Program, usage: str) -> None:
        self.program, self.usage = program, usage

    @property
    def ndim(self) -> int:
        return len(self.shape)

    def _whole(self, what: str) -> TraceError:
        return self.program.fail(f"{what}: {self.usage}")

    def __array__(self, *args: Any, **kwargs: Any) -> np.ndarray:
        raise self._whole("used whole (np.asarray, or an operation on all of it)")

    def __array_ufunc__(self, ufunc: np.ufunc, method: str, *inputs: Any, **kwargs: Any) -> Any:
        raise self._whole(f"np.{ufunc.__name__} on all of it")

    def __array_function__(self, func: Any, types: Any, args: Any, kwargs: Any) -> Any:
        raise self._whole(f"np.{func.__name__} on all of it")

    def __bool__(self) -> bool:
        raise self._whole("Python branches on it")

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        raise self._whole(f".{name}")


class _Table(_Symbolic):
    """A parameter of shape (N, j): its rows are vectors (j,), its entries scalars."""

    def __init__(self, program: _Program, rows: list[Traced]) -> None:
        super().__init__(program, "a parameter of shape (N, j) is read by rows (p[i], "
                                  "p[i, c], for row in p)")
        self.rows = rows

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self.rows), len(self.rows[0].columns))

    def __len__(self) -> int:
        return len(self.rows)

    def __iter__(self):
        return iter(self.rows)

    def __getitem__(self, index: Any) -> Traced:
        if isinstance(index, tuple) and len(index) == 2 and isinstance(index[0], (int, np.integer)):
            return self.rows[int(index[0])][index[1]]
        if isinstance(index, tuple) and len(index) == 1:
            index = index[0]
        if isinstance(index, (int, np.integer)):
            return self.rows[int(index)]
        raise self._whole(f"indexing with {index!r}")


class _Trajectory(_Symbolic):
    """pytorch_mppi's trajectories for a two-argument terminal cost, (1, K, T, j): the
    states, of which the last (`states[..., -1, :]`, any index of the state axis) can be
    read, or the controls (`last` None), which cannot."""

    def __init__(self, program: _Program, last: Traced | None, k: int, horizon: int,
                 width: int) -> None:
        what = "states" if last is not None else "actions"
        super().__init__(program, f"the terminal cost's {what} (pytorch_mppi's "
                                  f"{'first' if last is not None else 'second'} argument): a "
                                  "traced terminal cost sees the last state alone, "
                                  "states[..., -1, :]")
        self.last, self.k, self.horizon, self.width = last, k, horizon, width

    @property
    def shape(self) -> tuple[int, ...]:
        return (1, self.k, self.horizon, self.width)

    def __len__(self) -> int:
        return 1

    def __getitem__(self, index: Any) -> Traced:
        if self.last is None:
            raise self._whole("read")
        index = index if isinstance(index, tuple) else (index,)
        if Ellipsis in index:
            i = index.index(Ellipsis)
            index = index[:i] + (slice(None),) * (4 - len(index) + 1) + index[i + 1:]
        index = index + (slice(None),) * (4 - len(index))
        if len(index) != 4:
            raise self._whole(f"indexing with {index!r}")
        m, k, t, i = index
        if isinstance(m, slice) and m == slice(None):
            lead = 1
        elif isinstance(m, (int, np.integer)) and int(m) in (0, -1):
            lead = 0
        else:
            raise self._whole(f"indexing the leading axis with {m!r}")
        if not (isinstance(k, slice) and k == slice(None)):
            raise self._whole(f"indexing the batch axis with {k!r}")
        if not (isinstance(t, (int, np.integer)) and int(t) in (-1, self.horizon - 1)):
            raise self._whole(f"reading the states at step {t!r}")
        last = self.last
        cols = last._column_index((slice(None), i))
        one = isinstance(i, (int, np.integer))
        return Traced(self.program, [last.columns[c] for c in cols], not one, self.k,
                      writable=False, lead=lead)


def _parameter(p: _Program, k: int, first: int, shape: tuple[int, ...]) -> Any:
    """The symbolic parameter of `shape` whose entries are parameters first, first + 1, …
    (row-major)."""
    regs = [p.emit({"param": first + i}) for i in range(int(np.prod(shape, dtype=int)))]
    if len(shape) == 0:
        return Traced(p, regs, False, k, writable=False, scalar=True)
    if len(shape) == 1:
        return Traced(p, regs, False, k, writable=False, row=True)
    j = shape[1]
    return _Table(p, [Traced(p, regs[r * j:(r + 1) * j], False, k, writable=False, row=True)
                      for r in range(shape[0])])


def _trace(function: Callable, inputs: Callable[[_Program], tuple[list[Any], dict[str, Any]]],
           shapes: tuple[tuple[int, ...], ...], name: str) -> dict[str, Any]:
    """The program of `function` called on the symbolic inputs `inputs` makes (its
    arguments and keyword arguments), and its outputs, checked to have one of `shapes`."""
    p = _Program(function)
    args, kwargs = inputs(p)
    try:
        result = function(*args, **kwargs)
    except TraceError:
        raise
    except Exception as e:  # an error of numpy's or the model's own on a traced array
        raise p.fail(f"{type(e).__name__}: {e}") from e
    wanted = " or ".join(str(s) for s in shapes)
    if not isinstance(result, Traced):
        raise p.fail(f"it returned {type(result).__name__}, not an array computed from its "
                     f"inputs; {name} must return shape {wanted}")
    if result.shape not in shapes:
        raise p.fail(f"it returned shape {result.shape}; {name} must return {wanted}")
    return {"ops": p.ops, "outputs": list(result.columns)}


def trace_model(dynamics: Callable, running_cost: Callable, terminal_state_cost: Callable | None,
                nx: int, nu: int, k: int, step_dependent: bool, *,
                params: dict[str, tuple[int, ...]] | None = None,
                uses: dict[str, list[str]] | None = None, trajectory: bool = False,
                horizon: int = 1, u_scale: float = 1.0) -> dict[str, Any]:
    """The programs of a model (what `tmppi._tmppi.ModelPlanner` takes), or a
    `TraceError` saying what could not be traced. `params` are the parameters' shapes,
    in order (their entries are the model's parameters, row-major); `uses` names the
    ones each function (`dynamics`, `stage`, `terminal`) takes as keyword arguments.
    `trajectory`: the terminal cost is pytorch_mppi's `(states, actions)` over
    `horizon` steps. `u_scale` multiplies the controls the functions see. The model is
    traced twice: a model whose program changes between calls depends on something
    besides its inputs, which a program cannot follow."""
    options = dict(params=params or {}, uses=uses or {}, trajectory=trajectory,
                   horizon=horizon, u_scale=u_scale)
    first = _trace_once(dynamics, running_cost, terminal_state_cost, nx, nu, k, step_dependent,
                        **options)
    second = _trace_once(dynamics, running_cost, terminal_state_cost, nx, nu, k, step_dependent,
                         **options)
    for part in first:
        if first[part] != second[part]:
            function = {"dynamics": dynamics, "stage": running_cost}.get(part, terminal_state_cost)
            raise _Program(function).fail("it computes something else on a second call (it "
                                           "depends on more than its inputs)")
    return first


def _trace_once(dynamics: Callable, running_cost: Callable, terminal_state_cost: Callable | None,
                nx: int, nu: int, k: int, step_dependent: bool, *,
                params: dict[str, tuple[int, ...]], uses: dict[str, list[str]],
                trajectory: bool, horizon: int, u_scale: float) -> dict[str, Any]:
    offsets, first = {}, 0
    for name, shape in params.items():
        offsets[name] = first
        first += int(np.prod(shape, dtype=int))

    def keywords(p: _Program, part: str) -> dict[str, Any]:
        return {name: _parameter(p, k, offsets[name], params[name]) for name in uses.get(part, [])}

    def inputs(part: str) -> Callable[[_Program], tuple[list[Any], dict[str, Any]]]:
        def make(p: _Program) -> tuple[list[Any], dict[str, Any]]:
            x = Traced(p, [p.emit({"state": i}) for i in range(nx)], True, k, writable=False)
            u = Traced(p, [p.emit({"control": i}) for i in range(nu)], True, k, writable=False)
            if u_scale != 1.0:
                u = u * float(u_scale)
                u.writable = False
            args = [x, u]
            if step_dependent:
                args.append(Traced(p, [p.emit("step")], False, k, writable=False, scalar=True))
            return args, keywords(p, part)
        return make

    def terminal_inputs(p: _Program) -> tuple[list[Any], dict[str, Any]]:
        x = Traced(p, [p.emit({"state": i}) for i in range(nx)], True, k, writable=False)
        if trajectory:
            args = [_Trajectory(p, x, k, horizon, nx), _Trajectory(p, None, k, horizon, nu)]
        else:
            args = [x]
        return args, keywords(p, "terminal")

    model = {
        "dynamics": _trace(dynamics, inputs("dynamics"), ((k, nx),), "dynamics"),
        "stage": _trace(running_cost, inputs("stage"), ((k,),), "running_cost"),
        "terminal": None,
    }
    if terminal_state_cost is not None:
        shapes = ((k,), (1, k)) if trajectory else ((k,),)
        model["terminal"] = _trace(terminal_state_cost, terminal_inputs, shapes,
                                   "terminal_state_cost")
    return model


def trace_state_function(function: Callable, nx: int, k: int, name: str, *,
                         params: dict[str, tuple[int, ...]] | None = None,
                         uses: list[str] | None = None) -> dict[str, Any]:
    """The program of `function(x, **params) -> (K,)` over the states alone (no control,
    no step), as a task's success test (`tmppi.Task(success=...)`): its one output,
    anything but 0 where it holds. `params` are the parameters' shapes in order, `uses`
    the ones it takes by name. A `TraceError` names `name` and says what could not be
    traced; traced twice, as `trace_model` is, to refuse a function that depends on
    more than its inputs."""
    params = params or {}
    offsets, first = {}, 0
    for param, shape in params.items():
        offsets[param] = first
        first += int(np.prod(shape, dtype=int))

    def inputs(p: _Program) -> tuple[list[Any], dict[str, Any]]:
        x = Traced(p, [p.emit({"state": i}) for i in range(nx)], True, k, writable=False)
        return [x], {n: _parameter(p, k, offsets[n], params[n]) for n in uses or []}

    first_trace = _trace(function, inputs, ((k,),), name)
    if _trace(function, inputs, ((k,),), name) != first_trace:
        raise _Program(function).fail("it computes something else on a second call (it "
                                      "depends on more than its inputs)")
    return first_trace

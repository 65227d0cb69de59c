"""The numpy side of the bindings: the Rust side takes and gives float32 values as bytes."""

from __future__ import annotations

from typing import Any

import numpy as np

_F32 = np.dtype(np.float32)


def _floats(data: bytes, shape: tuple[int, ...]) -> np.ndarray:
    """float32 bytes from the Rust side as a writable array of `shape`."""
    return np.frombuffer(bytearray(data), dtype=np.float32).reshape(shape)


def _vector(x: Any, length: int, what: str) -> bytes:
    """`x` as `length` float32 values (bytes), or a ValueError naming `what` (the Rust
    side refuses non-finite values)."""
    a = np.asarray(x, dtype=np.float32)
    if a.shape != (length,):
        raise ValueError(f"{what} must have shape ({length},), not {a.shape}")
    return a.tobytes()

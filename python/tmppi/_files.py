"""The files the Python side reads itself (an evaluation's report.md and CSVs, a
dataset's manifest.json), read bounded: a path that is not a regular file (a FIFO, a
device, a socket, a folder; a symlink to /dev/zero) is refused by name without being
opened, and so is a file larger than `MAX_READ_BYTES`, before any of it is read."""

from __future__ import annotations

import os
import stat
from typing import Any

__all__ = ["MAX_READ_BYTES", "read_text"]

MAX_READ_BYTES = 256 << 20
"""The most the Python side reads of one file: 256 MiB (an evaluation of 100 episodes
writes about 0.3 MB of episodes.csv, a dataset of 200 maps about 0.2 MB of manifest)."""


def _kind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "not a regular file"


def _refuse_unless_regular(path: str, st: os.stat_result, cap: int) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{path}: is {_kind(st.st_mode)}, not a regular file: tmppi reads "
                         "only regular files")
    if st.st_size > cap:
        raise ValueError(f"{path}: is {st.st_size} bytes, larger than the {cap} bytes tmppi "
                         "reads of such a file")


def read_text(path: Any, cap: int = MAX_READ_BYTES) -> str:
    """The UTF-8 text of the regular file `path`, of at most `cap` bytes. What is not a
    regular file (after symlinks) or is larger is a ValueError naming it, refused on its
    `os.stat` before it is opened; a missing file is FileNotFoundError, as `open`'s."""
    name = os.fspath(path)
    _refuse_unless_regular(name, os.stat(name), cap)
    # Opened without blocking (a FIFO swapped in after the stat would otherwise block the
    # open), then checked again on the descriptor itself.
    fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "rb") as f:
        _refuse_unless_regular(name, os.fstat(f.fileno()), cap)
        data = f.read(cap + 1)
    if len(data) > cap:
        raise ValueError(f"{name}: grew past the {cap} bytes tmppi reads of such a file "
                         "while it was read")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{name}: is not UTF-8 text ({e})") from None

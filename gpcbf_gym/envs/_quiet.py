"""Keep PyBullet's C-level chatter (``pybullet build time: ...`` at import, ``argv[0]=`` at each
connection) off the user's standard output, so that a command's output can be piped and parsed.

PyBullet prints with C ``printf``, below Python's ``sys.stdout``: :func:`stdout_to_stderr`
points file descriptor 1 at descriptor 2 for the duration of the block, flushing the C buffers
before it restores it (a pipe is block-buffered: without the flush the text would come out later,
on the real stdout). Where descriptors cannot be duplicated it does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library handle on this platform
        pass


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Send everything written to file descriptor 1 inside the block to descriptor 2."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):
        yield
        return
    try:
        _flush_c_stdio()
        os.dup2(2, 1)
        yield
    finally:
        _flush_c_stdio()
        os.dup2(saved, 1)
        os.close(saved)

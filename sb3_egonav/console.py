"""Console hygiene: keep C libraries' start-up banners off the terminal, keep their real messages.

pybullet's extension module prints ``pybullet build time: <date>`` on standard error (file
descriptor 2, from C, so ``sys.stderr`` redirection does not catch it) the first time it is
imported in a process, which in a run with worker processes interleaves one banner per worker with
the progress bars. :func:`silence_pybullet_banner` imports it once with that one line filtered out;
every other line written during the import (a real warning or error) is written back unchanged.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import re
import sys
import tempfile
from collections.abc import Iterator

__all__ = ["drop_c_output_lines", "silence_pybullet_banner", "PYBULLET_BANNER"]

#: Regular expression of the line pybullet prints when imported.
PYBULLET_BANNER = r"^pybullet build time: "


def _flush_c_streams() -> None:
    """Flush the C library's stdio buffers (what C code printed but has not written yet)."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):
        pass


@contextlib.contextmanager
def drop_c_output_lines(pattern: str, fd: int = 2) -> Iterator[None]:
    """Capture what is written to file descriptor ``fd`` (from Python or C) inside the block; on
    exit, write back every captured line that does not match the regular expression ``pattern``.

    Where ``fd`` is not a real file descriptor (some notebook kernels) the block runs unfiltered.
    """
    regex = re.compile(pattern)
    stream = {1: sys.stdout, 2: sys.stderr}.get(fd)
    try:
        if stream is not None:
            stream.flush()
        saved = os.dup(fd)
    except (OSError, ValueError, AttributeError):
        yield
        return
    with tempfile.TemporaryFile() as capture:
        try:
            os.dup2(capture.fileno(), fd)
            try:
                yield
            finally:
                if stream is not None:
                    with contextlib.suppress(OSError, ValueError):
                        stream.flush()
                _flush_c_streams()
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            capture.seek(0)
            kept = [
                line
                for line in capture.read().splitlines(keepends=True)
                if not regex.search(line.decode("utf-8", "replace"))
            ]
            if kept:
                os.write(fd, b"".join(kept))


def silence_pybullet_banner() -> None:
    """Import pybullet now with its build-time banner filtered out (nothing else is hidden).

    Does nothing when pybullet is already imported or is not installed (the import that needs it
    then raises as usual).
    """
    if "pybullet" in sys.modules:
        return
    with drop_c_output_lines(PYBULLET_BANNER, fd=2):
        try:
            importlib.import_module("pybullet")
        except ImportError:
            pass

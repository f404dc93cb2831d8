"""What the user sees on the console: the command line's shared conventions (help formatting,
exit status) and C libraries' start-up banners kept off the terminal.

Command-line parsers made with :func:`command_parser` show every flag's default, take no
abbreviated flags and document the exit status (:data:`EXIT_STATUS_HELP`).

pybullet's extension module prints ``pybullet build time: <date>`` on standard error (file
descriptor 2, from C, so ``sys.stderr`` redirection does not catch it) the first time it is
imported in a process, which in a run with worker processes interleaves one banner per worker with
the progress bars. :func:`sb3_egonav.sim.world.import_pybullet` imports it with :func:`drop_c_output_lines`: that one line filtered out;
every other line written during the import (a real warning or error) is written back unchanged.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from typing import Any

from sb3_egonav._deprecated import moved_name

__all__ = [
    "EXIT_OK",
    "EXIT_FAILED",
    "EXIT_USAGE",
    "EXIT_INTERRUPTED",
    "EXIT_STATUS_HELP",
    "HelpFormatter",
    "command_parser",
    "drop_c_output_lines",
    "PYBULLET_BANNER",
]

#: Exit status of every ``sb3-egonav`` command.
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_STATUS_HELP = (
    "exit status: 0 done; 1 the command failed while running (the message says why); "
    "2 the command line is wrong (unknown command or flag, bad value, flags that do not go "
    "together; the command's usage is printed); 130 interrupted by Ctrl-C (an evaluation keeps "
    "its finished episodes: run the same command again to resume)"
)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each flag's default, where it has one (``None`` and ``False`` defaults are
    left to the help text, which says what leaving the flag out means)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "%(default)" in text or "default:" in text:
            return text
        if action.default is None or action.default is False or action.default == []:
            return text
        if action.default is argparse.SUPPRESS:
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            text += " (default: %(default)s)"
        return text


def command_parser(
    prog: str | None = None, description: str | None = None, **kwargs: Any
) -> argparse.ArgumentParser:
    """An :class:`argparse.ArgumentParser` with the command line's conventions: defaults shown,
    no abbreviated flags, the exit status in the epilog (unless ``epilog`` is given)."""
    kwargs.setdefault("formatter_class", HelpFormatter)
    kwargs.setdefault("allow_abbrev", False)
    kwargs.setdefault("epilog", EXIT_STATUS_HELP)
    return argparse.ArgumentParser(prog=prog, description=description, **kwargs)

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


def __getattr__(name: str) -> Any:
    if name == "silence_pybullet_banner":  # the simulator imports pybullet without its banner
        return moved_name(__name__, name, "sb3_egonav.sim.world", "import_pybullet")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

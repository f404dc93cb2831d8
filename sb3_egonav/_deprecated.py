"""Old names of moved modules and functions, kept working (with a ``DeprecationWarning``) for one
release.

A moved module leaves a two-line module at its old path::

    from sb3_egonav._deprecated import moved_module

    __getattr__ = moved_module(__name__, "sb3_egonav.pipelines.train_policy")

and a package whose names moved forwards them from its ``__getattr__`` with ``moved_name``. Nothing here imports the new
module before a name is used, so the old paths cost nothing until they are used.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable
from typing import Any

__all__ = ["moved_module", "moved_name"]


def _forward(old: str, new_module: str, name: str, stacklevel: int = 3) -> Any:
    """``new_module.name``, after a DeprecationWarning naming both places."""
    warnings.warn(
        f"{old} has moved to {new_module}.{name}; the old name goes in the next release",
        DeprecationWarning,
        stacklevel=stacklevel,
    )
    return getattr(importlib.import_module(new_module), name)


def moved_module(old: str, new: str) -> Callable[[str], Any]:
    """The ``__getattr__`` of a module that moved from ``old`` to ``new``.

    Run as a script (``python -m <old>``), it says where the command line is now and exits
    with status 2.
    """
    if old == "__main__":
        raise SystemExit(f"this module has moved to {new}; its command line is now 'sb3-egonav COMMAND' "
                         "(sb3-egonav --help lists the commands)")

    def __getattr__(name: str) -> Any:
        if name.startswith("__") or not hasattr(importlib.import_module(new), name):
            raise AttributeError(f"module {old!r} has no attribute {name!r}")
        return _forward(f"{old}.{name}", new, name)

    return __getattr__


def moved_name(package: str, name: str, new_module: str, new_name: str | None = None) -> Any:
    """``new_module.new_name`` (default: the same name), for a package's ``__getattr__`` whose
    ``name`` moved to ``new_module``."""
    return _forward(f"{package}.{name}", new_module, new_name or name, stacklevel=4)

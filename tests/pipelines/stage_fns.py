"""Stage functions for the Ray stage tests: importable by name in Ray's worker processes."""

from __future__ import annotations

import json
import time
from pathlib import Path


def write_span(path: str, name: str, seconds: float) -> str:
    """Sleep ``seconds``, then write when this stage ran (``<path>/<name>.json``); return ``name``."""
    start = time.time()
    time.sleep(seconds)
    Path(path, f"{name}.json").write_text(json.dumps({"start": start, "end": time.time()}))
    return name


def meet(path: str, name: str, other: str, timeout: float = 60.0) -> str:
    """Mark ``name`` as running, then wait until stage ``other`` runs too; raise if it does not
    start within ``timeout`` seconds (the two were not run at the same time). Return ``name``."""
    start = time.time()
    Path(path, f"{name}.running").touch()
    while not Path(path, f"{other}.running").exists():
        if time.time() - start > timeout:
            raise TimeoutError(f"stage {other!r} did not run while {name!r} did")
        time.sleep(0.02)
    Path(path, f"{name}.json").write_text(json.dumps({"start": start, "end": time.time()}))
    return name


def fail(message: str) -> None:
    """A stage that raises."""
    raise ValueError(message)

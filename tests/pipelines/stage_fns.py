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


def fail(message: str) -> None:
    """A stage that raises."""
    raise ValueError(message)

"""A collection worker for the Ray tests (a module of its own, so that Ray actors import it by
name): the real collector, whose actor dies once right after writing a given shard."""

from __future__ import annotations

import os
from typing import Any

from sb3_egonav.pipelines.collect import _Collector
from sb3_egonav.rollout.pool import Task


class DiesAfterWriting:
    """Collects as :class:`~sb3_egonav.pipelines.collect._Collector`; the first time it has
    written shard ``shard`` (a file name) its process dies (``os._exit``) before the result
    reaches the driver — the marker file says it did."""

    def __init__(self, marker: str, shard: str, *collector_args: Any) -> None:
        self.marker, self.shard = marker, shard
        self.collector = _Collector(*collector_args)

    def __call__(self, task: Task) -> dict[str, Any]:
        result = self.collector(task)
        if os.path.basename(task.payload["path"]) == self.shard and not os.path.exists(self.marker):
            open(self.marker, "w").close()
            os._exit(1)
        return result

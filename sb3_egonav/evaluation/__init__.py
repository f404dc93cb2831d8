"""Evaluation: run any agent on an episode split, keep per-episode records, make tables and plots.

Importing this package is cheap (numpy only): plotting and video names are loaded on first use,
and matplotlib, torch and the env are imported only by the functions that need them. The
``evaluate`` function is bound eagerly because its submodule has the same name: binding it
lazily would let a later ``import sb3_egonav.evaluation.evaluate`` replace the function by the
module.

Example:
    >>> from sb3_egonav.evaluation import evaluate
    >>> result = evaluate("expert", split="val", n_episodes=10)  # doctest: +SKIP
    >>> print(result.table())  # doctest: +SKIP
"""

from __future__ import annotations

import importlib
from typing import Any

from sb3_egonav.evaluation.evaluate import (
    AGENT_HELP,
    EvaluationConfig,
    EvaluationInterrupted,
    EvaluationResult,
    episode_seed,
    evaluate,
    load_pretrained,
    load_sb3_model,
    make_runner,
    resolve_agent,
    run_episode,
)
from sb3_egonav.evaluation.records import (
    EpisodeRecord,
    format_table,
    read_records,
    records_to_csv,
    write_records,
)

#: Lazily loaded public name -> submodule that defines it.
_EXPORTS: dict[str, str] = {
    "plot_trajectory": "plots",
    "plot_error_histograms": "plots",
    "plot_metric_bars": "plots",
    "record_episode_video": "video",
    "collect_egomotion_stats": "egomotion_stats",
    "plot_egomotion_stats": "egomotion_stats",
    "evaluate_odometer": "odometry",
    "compare_records": "compare",
    "Comparison": "compare",
    "odometry_drift": "odometry",
}

__all__ = [
    "AGENT_HELP",
    "EpisodeRecord",
    "EvaluationConfig",
    "EvaluationInterrupted",
    "EvaluationResult",
    "episode_seed",
    "evaluate",
    "format_table",
    "load_pretrained",
    "load_sb3_model",
    "make_runner",
    "read_records",
    "records_to_csv",
    "resolve_agent",
    "run_episode",
    "write_records",
    *sorted(_EXPORTS),
]


def __getattr__(name: str) -> Any:
    """Import the submodule defining ``name`` on first access."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """Module attributes, lazy exports included."""
    return sorted(set(globals()) | set(_EXPORTS))

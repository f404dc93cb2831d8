"""Per-episode evaluation records: JSON-lines files, CSV export and paper-style tables.

One line of a records file is one episode (:class:`EpisodeRecord` as a JSON object). Whole-file
writes are atomic (temporary file + ``os.replace``); appends write whole lines with one call.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav.fileio import atomic_write_bytes

__all__ = [
    "EpisodeRecord",
    "write_records",
    "read_records",
    "records_to_csv",
    "format_table",
    "METRIC_LABELS",
    "source_label",
]

def _scene_names(scenes: Any) -> list[str]:
    """The names of what ``make_env(scenes=...)`` was given (files and folders by their names)."""
    if scenes is None:
        return []
    if isinstance(scenes, (str, os.PathLike)):
        p = Path(os.fspath(scenes))
        return [p.name or p.resolve().name or str(p)]
    paths = getattr(scenes, "paths", None)  # MeshScenes
    if paths is not None:
        return [n for q in paths for n in _scene_names(q)]
    scene_id = getattr(scenes, "scene_id", None)  # SceneSpec
    if isinstance(scene_id, str):
        return [scene_id]
    ids = getattr(scenes, "ids", None)  # SceneSet
    if ids is not None:
        return list(ids) or [Path(f).name for f in getattr(scenes, "folders", ())]
    if isinstance(scenes, Iterable):
        return [n for item in scenes for n in _scene_names(item)]
    return [str(scenes)]


def source_label(env_kwargs: Mapping[str, Any] | None, split: str) -> str:
    """What an evaluation's records and tables name as its split.

    ``split`` for the built-in houses; with your own scenes, the episode file's name
    (``"val.json.gz"``), else the scenes' (a folder's or a mesh file's name, ``"my_scans"``;
    several joined by ``+``, the first three and how many more).
    """
    kw = env_kwargs or {}
    episodes = kw.get("episodes")
    if isinstance(episodes, (str, os.PathLike)):
        return Path(os.fspath(episodes)).name
    names = list(dict.fromkeys(_scene_names(kw.get("scenes"))))
    if not names:
        return split
    return "+".join(names) if len(names) <= 3 else "+".join(names[:3]) + f"+{len(names) - 3} more"


#: Column headers of :func:`format_table` (arrow: higher or lower is better), as in the paper.
METRIC_LABELS: dict[str, str] = {
    "softspl": "SoftSPL ↑",
    "softspl_unclipped": "SoftSPL (unclipped) ↑",
    "spl": "SPL ↑",
    "success": "Succ. ↑",
    "distance_to_goal": "geo_d_T ↓",
    "path_length": "path length",
    "collisions": "collisions ↓",
    "steps": "steps",
}

_FLAT_FIELDS = (
    "episode_index",
    "episode_id",
    "scene_id",
    "agent",
    "localization",
    "preset",
    "split",
    "seed",
)


def _jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays and tuples (recursively) to plain JSON types."""
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def _poses(name: str, value: Any, width: int) -> list[list[float]]:
    """Validate a list of poses/points of ``width`` numbers each; return plain lists."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 0:
        return []
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must have shape (N, {width}), got {arr.shape}")
    return arr.tolist()


@dataclass
class EpisodeRecord:
    """Everything recorded about one evaluated episode.

    Attributes:
        episode_index: index of the episode in its split's episode list.
        episode_id: the episode's id (``info["episode_id"]``).
        scene_id: scene of the episode.
        agent: agent name (a table row label).
        localization: localization mode (``"gt"``, ``"none"``, ``"dead_reckoning"``, ``"ego"``).
        preset: env preset name.
        split: episode split name.
        seed: seed passed to ``env.reset`` for this episode.
        metrics: the episode's metrics (keys of :data:`sb3_egonav.metrics.METRIC_KEYS`).
        trajectory: true poses ``[x, y, yaw]`` from the start to the end, one per step plus one.
        estimated_trajectory: the agent's estimated poses, aligned with ``trajectory`` (equal to
            it under GT localization).
        goal: goal ``[x, y]`` in the world.
        start_pose: start ``[x, y, yaw]``.
        actions: the actions taken.
        shortest_path: optional geodesic shortest path ``[[x, y], ...]`` from start to goal.
        extra: free-form additional data (JSON-serialisable).
    """

    episode_index: int
    episode_id: str
    scene_id: str
    agent: str
    localization: str
    preset: str
    split: str
    seed: int | None
    metrics: dict[str, float]
    trajectory: list[list[float]] = field(default_factory=list)
    estimated_trajectory: list[list[float]] = field(default_factory=list)
    goal: list[float] = field(default_factory=list)
    start_pose: list[float] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)
    shortest_path: list[list[float]] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Normalise array-likes to plain lists and validate shapes."""
        self.episode_index = int(self.episode_index)
        self.episode_id = str(self.episode_id)
        self.scene_id = str(self.scene_id)
        self.seed = None if self.seed is None else int(self.seed)
        if not isinstance(self.metrics, Mapping):
            raise TypeError(f"metrics must be a dict, got {type(self.metrics).__name__}")
        self.metrics = {str(k): float(v) for k, v in self.metrics.items()}
        self.trajectory = _poses("trajectory", self.trajectory, 3)
        self.estimated_trajectory = _poses("estimated_trajectory", self.estimated_trajectory, 3)
        if self.estimated_trajectory and len(self.estimated_trajectory) != len(self.trajectory):
            raise ValueError(
                f"estimated_trajectory has {len(self.estimated_trajectory)} poses but "
                f"trajectory has {len(self.trajectory)}"
            )
        self.goal = [float(v) for v in np.asarray(self.goal, dtype=np.float64).ravel()]
        if self.goal and len(self.goal) != 2:
            raise ValueError(f"goal must be [x, y], got {self.goal}")
        self.start_pose = [float(v) for v in np.asarray(self.start_pose, dtype=np.float64).ravel()]
        if self.start_pose and len(self.start_pose) != 3:
            raise ValueError(f"start_pose must be [x, y, yaw], got {self.start_pose}")
        self.actions = [int(a) for a in self.actions]
        if self.shortest_path is not None:
            self.shortest_path = _poses("shortest_path", self.shortest_path, 2)
        self.extra = _jsonable(dict(self.extra))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict of the record."""
        return _jsonable(asdict(self))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EpisodeRecord:
        """Build a record from a dict (as written by :meth:`to_dict`).

        Raises:
            ValueError: a required key is missing or an unknown key is present.
        """
        if not isinstance(data, Mapping):
            raise TypeError(f"a record must be a JSON object, got {type(data).__name__}")
        names = {f.name for f in fields(cls)}
        required = {
            f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING
        }
        missing = sorted(required - set(data))
        if missing:
            raise ValueError(f"record is missing keys {missing}")
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"record has unknown keys {unknown}; valid keys: {sorted(names)}")
        return cls(**dict(data))

    def flat(self) -> dict[str, Any]:
        """One flat row: identification columns followed by the metrics."""
        row: dict[str, Any] = {name: getattr(self, name) for name in _FLAT_FIELDS}
        row.update(self.metrics)
        return row


def _as_record(record: EpisodeRecord | Mapping[str, Any], index: int) -> EpisodeRecord:
    """Coerce ``record`` to :class:`EpisodeRecord`, naming its position on error."""
    if isinstance(record, EpisodeRecord):
        return record
    try:
        return EpisodeRecord.from_dict(record)
    except (TypeError, ValueError) as exc:
        raise type(exc)(f"record {index}: {exc}") from exc


def _dumps(record: EpisodeRecord) -> str:
    """One JSON line (no NaN allowed: it is not JSON)."""
    try:
        return json.dumps(record.to_dict(), allow_nan=False, separators=(",", ":"))
    except ValueError as exc:
        raise ValueError(f"episode {record.episode_id!r}: record has NaN/inf values") from exc


def write_records(
    path: str | os.PathLike[str],
    records: Iterable[EpisodeRecord | Mapping[str, Any]],
    append: bool = False,
) -> Path:
    """Write episode records as JSON lines.

    Args:
        path: destination file (parent directories are created).
        records: :class:`EpisodeRecord` objects or dicts in their :meth:`~EpisodeRecord.to_dict`
            form.
        append: add to the end of an existing file (created if missing) with a single write of
            whole lines; otherwise the file is replaced atomically (temporary file in the same
            directory, then ``os.replace``), so readers never see a half-written file.

    Returns:
        The path written.
    """
    path = Path(path)
    lines = [_dumps(_as_record(r, i)) + "\n" for i, r in enumerate(records)]
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = "".join(lines).encode("utf-8")
    if append:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            size = os.fstat(fd).st_size
            if size > 0:
                with open(path, "rb") as f:
                    f.seek(size - 1)
                    if f.read(1) != b"\n":  # an earlier writer died mid-line: keep lines apart
                        payload = b"\n" + payload
            os.write(fd, payload)
            os.fsync(fd)
        finally:
            os.close(fd)
        return path
    return atomic_write_bytes(path, payload)


def read_records(
    path: str | os.PathLike[str], *, skip_partial_last: bool = False
) -> list[EpisodeRecord]:
    """Read a JSON-lines records file written by :func:`write_records`.

    Blank lines are skipped.

    Args:
        path: the records file.
        skip_partial_last: ignore a last line that has no line end and does not parse (a write
            cut short when the process was killed); any other bad line is still an error.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a line is not valid JSON or not a valid record (the message names the file
            and the 1-based line number).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"records file not found: {path}")
    out: list[EpisodeRecord] = []
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = f.readlines()
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            data = json.loads(line)
            out.append(EpisodeRecord.from_dict(data))
        except (json.JSONDecodeError, TypeError, ValueError) as exc:
            if skip_partial_last and lineno == len(lines) and not line.endswith("\n"):
                break
            raise ValueError(f"{path}:{lineno}: corrupted episode record: {exc}") from exc
    return out


def records_to_csv(
    records: Iterable[EpisodeRecord | Mapping[str, Any]], path: str | os.PathLike[str]
) -> Path:
    """Export the flat columns (identification + metrics) of records to a CSV file.

    The file is written atomically. Metric columns are the union over records, in first-seen
    order; a record lacking a metric gets an empty cell.

    Returns:
        The path written.
    """
    recs = [_as_record(r, i) for i, r in enumerate(records)]
    rows = [r.flat() for r in recs]
    columns: list[str] = list(_FLAT_FIELDS)
    for row in rows:
        for key in row:
            if key not in columns:
                columns.append(key)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return atomic_write_bytes(path, buf.getvalue().encode("utf-8"))


def _cell(stats: Mapping[str, float], ci: str, precision: int) -> str:
    """Format one table cell: ``mean ± half-width`` or ``mean [low, high]``."""
    mean, low, high = float(stats["mean"]), float(stats["low"]), float(stats["high"])
    if ci == "pm":
        half = (high - low) / 2.0
        return f"{mean:.{precision}f} ± {half:.{precision}f}"
    if ci == "interval":
        return f"{mean:.{precision}f} [{low:.{precision}f}, {high:.{precision}f}]"
    return f"{mean:.{precision}f}"


def format_table(
    rows: Mapping[str, Mapping[str, Mapping[str, float]]],
    metrics: Sequence[str] = ("softspl", "spl", "success", "distance_to_goal"),
    fmt: str = "markdown",
    ci: str = "pm",
    precision: int = 3,
    name_header: str = "Agent",
) -> str:
    """Tabulate aggregated metrics of several agents, as in the paper's Table 1.

    Args:
        rows: ``{row name: aggregate dict}`` where each aggregate dict is the output of
            :func:`sb3_egonav.metrics.aggregate` (``{metric: {mean, low, high, n}}``).
        metrics: columns, in order.
        fmt: ``"markdown"`` (cells ``mean ± half CI`` or ``mean [low, high]``) or ``"csv"``
            (numeric columns ``metric, metric_low, metric_high`` per metric and ``n``).
        ci: markdown cell style: ``"pm"`` (± half the CI width), ``"interval"`` (``[low, high]``)
            or ``"none"`` (mean only).
        precision: decimals.
        name_header: header of the first column.

    Returns:
        The table as text (ending with a newline).

    Raises:
        ValueError: unknown ``fmt``/``ci``, or no rows.
        KeyError: a row lacks a requested metric.
    """
    if fmt not in ("markdown", "csv"):
        raise ValueError(f"fmt must be 'markdown' or 'csv', got {fmt!r}")
    if ci not in ("pm", "interval", "none"):
        raise ValueError(f"ci must be 'pm', 'interval' or 'none', got {ci!r}")
    if not rows:
        raise ValueError("format_table needs at least one row")
    metrics = list(metrics)
    for name, agg in rows.items():
        for m in metrics:
            if m not in agg:
                raise KeyError(f"row {name!r} has no metric {m!r}; it has {sorted(agg)}")
    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        header = [name_header.lower()]
        for m in metrics:
            header += [m, f"{m}_low", f"{m}_high"]
        writer.writerow(header + ["n"])
        for name, agg in rows.items():
            row: list[Any] = [name]
            for m in metrics:
                row += [repr(float(agg[m][k])) for k in ("mean", "low", "high")]
            n = agg[metrics[0]].get("n", math.nan) if metrics else math.nan
            writer.writerow(row + [int(n) if math.isfinite(n) else ""])
        return buf.getvalue()
    header = [name_header] + [METRIC_LABELS.get(m, m) for m in metrics] + ["n"]
    body = []
    for name, agg in rows.items():
        n = agg[metrics[0]].get("n", math.nan) if metrics else math.nan
        cells = [_cell(agg[m], ci, precision) for m in metrics]
        body.append([str(name)] + cells + [str(int(n)) if math.isfinite(n) else ""])
    widths = [max(len(r[j]) for r in [header] + body) for j in range(len(header))]
    lines = ["| " + " | ".join(h.ljust(w) for h, w in zip(header, widths)) + " |"]
    lines.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in body:
        lines.append("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |")
    return "\n".join(lines) + "\n"

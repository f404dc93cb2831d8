"""Two agents' records on the same episodes, compared: paired differences, ratios and wins.

Two evaluations of the same episodes (another odometer hot-swapped in, a fine-tuned policy, a
stopping rule) differ by less than either one's own bootstrap interval, as those intervals hold
the episodes' spread too: some goals are hard for every agent. Pairing the records episode by
episode removes it. :func:`compare_records` pairs two records files by ``(scene_id,
episode_id)`` (a partial run against a finished one compares on the episodes both have) and
gives, per metric, both means, the paired difference and ratio with their bootstrap intervals,
and how many episodes each side scores higher on; ``sb3-egonav compare A B`` prints it.

Example:
    >>> from sb3_egonav.evaluation.compare import compare_records
    >>> print(compare_records("ego.jsonl", "gt.jsonl").table())  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Mapping, Sequence

from sb3_egonav.evaluation.records import EpisodeRecord, read_records
from sb3_egonav.metrics import paired_difference, paired_ratio

__all__ = ["Comparison", "compare_records", "pair_records"]

RecordsArg = str | os.PathLike[str] | Iterable[EpisodeRecord]


def _load(records: RecordsArg, label: str) -> tuple[list[EpisodeRecord], str]:
    """The records and a label for them (the file name, or ``label`` for records in memory)."""
    if isinstance(records, (str, os.PathLike)):
        return read_records(records, skip_partial_last=True), os.fspath(records)
    return list(records), label


def _keyed(records: list[EpisodeRecord], label: str) -> dict[tuple[str, str], EpisodeRecord]:
    """Records by episode; a repeated episode is an error (records of two runs in one file)."""
    out: dict[tuple[str, str], EpisodeRecord] = {}
    for r in records:
        key = (str(r.scene_id), str(r.episode_id))
        if key in out:
            raise ValueError(f"{label}: episode {key[1]!r} of scene {key[0]!r} is recorded twice; "
                             "a records file holds one evaluation")
        out[key] = r
    return out


def pair_records(
    records: RecordsArg, reference: RecordsArg
) -> tuple[list[EpisodeRecord], list[EpisodeRecord], int, int]:
    """The records of the episodes both sides have, in ``records``' order.

    Args:
        records, reference: records files (a partial last line is left out) or records.

    Returns:
        ``(paired records, paired reference, episodes only in records, only in reference)``.

    Raises:
        ValueError: an episode recorded twice on one side, or no episode in common (the message
            names both sides' splits).
    """
    return _pair(*_load(records, "A"), *_load(reference, "B"))


def _pair(
    a: list[EpisodeRecord], label_a: str, b: list[EpisodeRecord], label_b: str
) -> tuple[list[EpisodeRecord], list[EpisodeRecord], int, int]:
    ka, kb = _keyed(a, label_a), _keyed(b, label_b)
    common = [k for k in ka if k in kb]
    if not common:
        splits = [sorted({f"{r.preset} {r.split}" for r in side}) or ["no records"] for side in (a, b)]
        raise ValueError(f"{label_a} ({', '.join(splits[0])}) and {label_b} ({', '.join(splits[1])}) "
                         "have no episode in common")
    return [ka[k] for k in common], [kb[k] for k in common], len(ka) - len(common), len(kb) - len(common)


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Per metric: ``a`` and ``b`` (the means on the common episodes), ``difference`` (a - b)
    with ``low`` / ``high``, ``ratio`` (a / b, None where b's mean is 0) with ``ratio_low`` /
    ``ratio_high``, and ``won`` / ``lost`` (episodes where a scores higher / lower)."""

    names: tuple[str, str]
    n: int
    only_a: int
    only_b: int
    metrics: Mapping[str, Mapping[str, float | None]]
    confidence: float = 0.95

    def table(self, precision: int = 3) -> str:
        """A markdown table, with a header line on the episodes compared."""
        a, b = self.names
        pct = f"{100 * self.confidence:g}%"
        lines = [
            f"{self.n} episodes in both ({self.only_a} only in A, {self.only_b} only in B); "
            f"A: {a}; B: {b}",
            "",
            f"| metric | A | B | A - B ({pct}, paired) | A / B ({pct}, paired) | A higher / B higher |",
            "|---|---|---|---|---|---|",
        ]
        f = f".{precision}f"
        for key, m in self.metrics.items():
            ratio = "-" if m["ratio"] is None else f"{m['ratio']:.2f} ({m['ratio_low']:.2f} to {m['ratio_high']:.2f})"
            lines.append(
                f"| {key} | {m['a']:{f}} | {m['b']:{f}} | {m['difference']:+{f}} ({m['low']:+{f}} to "
                f"{m['high']:+{f}}) | {ratio} | {int(m['won'])} / {int(m['lost'])} |"
            )
        return "\n".join(lines)


def _mean(records: list[EpisodeRecord], key: str) -> float:
    return sum(float(r.metrics[key]) for r in records) / len(records)


def compare_records(
    records: RecordsArg,
    reference: RecordsArg,
    keys: Sequence[str] = ("success", "spl", "softspl"),
    names: tuple[str, str] | None = None,
    n_boot: int = 1000,
    seed: int = 0,
    confidence: float = 0.95,
) -> Comparison:
    """Compare ``records`` (A) with ``reference`` (B) on the episodes both have (see the module
    docstring).

    Args:
        records, reference: records files (``evaluate --records``) or records.
        keys: the metrics compared.
        names: the two sides' names (default: the file names).
        n_boot, seed, confidence: the paired bootstrap (the same resamples for every metric).

    Raises:
        ValueError: no episode in common, an episode recorded twice, or bad bootstrap settings.
        KeyError: a metric that a record lacks.
    """
    (a_all, label_a), (b_all, label_b) = _load(records, "A"), _load(reference, "B")
    a, b, only_a, only_b = _pair(a_all, label_a, b_all, label_b)
    out: dict[str, dict[str, float | None]] = {}
    for key in keys:
        diff = paired_difference(a, b, key, n_boot=n_boot, seed=seed, confidence=confidence)
        row: dict[str, float | None] = {
            "a": _mean(a, key), "b": _mean(b, key), "ratio": None, "ratio_low": None, "ratio_high": None,
            **{k: diff[k] for k in ("difference", "low", "high", "won", "lost")},
        }
        if row["b"] != 0.0:
            ratio = paired_ratio(a, b, key, n_boot=n_boot, seed=seed, confidence=confidence)
            row.update(ratio=ratio["ratio"], ratio_low=ratio["low"], ratio_high=ratio["high"])
        out[key] = row
    return Comparison(names=tuple(names) if names is not None else (label_a, label_b), n=len(a), only_a=only_a, only_b=only_b, metrics=out,
                      confidence=float(confidence))

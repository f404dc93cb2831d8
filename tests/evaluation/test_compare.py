"""Paired comparison of two records files against the metrics' own paired functions."""

from __future__ import annotations

import pytest

from sb3_egonav.evaluation.compare import compare_records, pair_records
from sb3_egonav.evaluation.records import EpisodeRecord, write_records
from sb3_egonav.metrics import paired_difference, paired_ratio


def _rec(scene: str, ep: int, success: float, spl: float, split: str = "val") -> EpisodeRecord:
    return EpisodeRecord(episode_index=ep, episode_id=f"ep{ep}", scene_id=scene, agent="x", localization="gt",
                         preset="noisy", split=split, seed=ep, metrics={"success": success, "spl": spl})


def _files(tmp_path):
    a = [_rec("h0", i, float(i % 3 != 0), 0.1 * (i % 5)) for i in range(12)]
    # the reference: other order, two episodes more, one of A's missing (a partial run)
    b = [_rec("h0", i, float(i % 4 != 0), 0.05 * (i % 7)) for i in reversed(range(14)) if i != 5]
    write_records(tmp_path / "a.jsonl", a)
    write_records(tmp_path / "b.jsonl", b)
    return tmp_path / "a.jsonl", tmp_path / "b.jsonl", a, b


def test_records_pair_by_episode_whatever_their_order(tmp_path):
    fa, fb, a, b = _files(tmp_path)
    pa, pb, only_a, only_b = pair_records(fa, fb)
    assert [r.episode_id for r in pa] == [r.episode_id for r in pb] == [f"ep{i}" for i in range(12) if i != 5]
    assert (only_a, only_b) == (1, 2)


def test_comparison_equals_the_paired_metrics_on_the_common_episodes(tmp_path):
    fa, fb, a, b = _files(tmp_path)
    common = [i for i in range(12) if i != 5]
    ra = [a[i] for i in common]
    rb = [next(r for r in b if r.episode_id == f"ep{i}") for i in common]
    c = compare_records(fa, fb, keys=("success", "spl"), names=("new", "old"))
    for key in ("success", "spl"):
        d, q = paired_difference(ra, rb, key), paired_ratio(ra, rb, key)
        m = c.metrics[key]
        assert m["a"] == pytest.approx(sum(r.metrics[key] for r in ra) / 11)
        assert m["b"] == pytest.approx(sum(r.metrics[key] for r in rb) / 11)
        assert (m["difference"], m["low"], m["high"], m["won"], m["lost"]) == tuple(
            d[k] for k in ("difference", "low", "high", "won", "lost"))
        assert (m["ratio"], m["ratio_low"], m["ratio_high"]) == (q["ratio"], q["low"], q["high"])
    table = c.table()
    assert table.startswith("11 episodes in both (1 only in A, 2 only in B); A: new; B: old")
    assert "| success |" in table and "| spl |" in table


def test_comparison_errors_name_the_problem(tmp_path):
    fa, fb, a, b = _files(tmp_path)
    write_records(tmp_path / "test.jsonl", [_rec("t0", i, 1.0, 0.5, split="test") for i in range(3)])
    with pytest.raises(ValueError, match=r"\(noisy val\) and .*test.jsonl \(noisy test\) have no episode in common"):
        compare_records(fa, tmp_path / "test.jsonl")
    write_records(tmp_path / "twice.jsonl", a + a[:1])
    with pytest.raises(ValueError, match="recorded twice"):
        compare_records(tmp_path / "twice.jsonl", fb)
    with pytest.raises(KeyError, match="no metric 'softspl'"):
        compare_records(fa, fb, keys=("softspl",))
    zero = [_rec("h0", i, 0.0, 0.0) for i in range(12)]
    assert compare_records(fa, zero, keys=("success",)).metrics["success"]["ratio"] is None  # no ratio to a zero mean

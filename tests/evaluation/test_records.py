"""Tests of sb3_egonav.evaluation.records: JSON-lines round trip, CSV export, tables."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from sb3_egonav.evaluation.records import (
    EpisodeRecord,
    format_table,
    read_records,
    records_to_csv,
    write_records,
)
from sb3_egonav.metrics import aggregate


def _record(i: int, spl: float = 0.5) -> EpisodeRecord:
    traj = np.array([[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [0.25, 0.0, 0.1745]]) + i
    return EpisodeRecord(
        episode_index=i,
        episode_id=f"ep{i:03d}",
        scene_id="house_tiny_0000",
        agent="expert",
        localization="gt",
        preset="habitat2019",
        split="tiny",
        seed=1234 + i,
        metrics={"success": 1.0, "spl": spl, "softspl": 0.7, "distance_to_goal": 0.1},
        trajectory=traj,
        estimated_trajectory=traj + 0.01,
        goal=np.array([1.0, 2.0]),
        start_pose=traj[0],
        actions=[np.int64(1), 2, 0],
        shortest_path=[[0.0, 0.0], [1.0, 2.0]],
        extra={"note": np.float32(0.5)},
    )


def test_round_trip(tmp_path) -> None:
    recs = [_record(i, spl=0.1 * i) for i in range(4)]
    path = write_records(tmp_path / "sub" / "records.jsonl", recs)
    assert path.is_file()
    assert not list(path.parent.glob(".*.tmp"))  # temp file replaced, not left behind
    back = read_records(path)
    assert back == recs
    assert back[2].trajectory[1] == [2.25, 2.0, 2.0]
    assert back[0].actions == [1, 2, 0]
    # dict input is accepted and validated
    write_records(path, [r.to_dict() for r in recs[:2]])
    assert read_records(path) == recs[:2]


def test_append(tmp_path) -> None:
    path = tmp_path / "r.jsonl"
    write_records(path, [_record(0)], append=True)  # creates the file
    write_records(path, [_record(1), _record(2)], append=True)
    assert [r.episode_index for r in read_records(path)] == [0, 1, 2]
    # a writer that died mid-line: the next append starts on a fresh line
    with open(path, "a") as f:
        f.write('{"episode_index": 9')
    write_records(path, [_record(3)], append=True)
    lines = path.read_text().splitlines()
    assert lines[-1].startswith('{"episode_index":3')
    with pytest.raises(ValueError, match=r"r\.jsonl:4: corrupted episode record"):
        read_records(path)


def test_overwrite_is_whole_file(tmp_path) -> None:
    path = tmp_path / "r.jsonl"
    write_records(path, [_record(i) for i in range(3)])
    write_records(path, [_record(7)])
    assert [r.episode_index for r in read_records(path)] == [7]


def test_corrupted_lines_name_file_and_line(tmp_path) -> None:
    path = tmp_path / "bad.jsonl"
    good = json.dumps(_record(0).to_dict())
    path.write_text(good + "\n\n" + "{not json\n")
    with pytest.raises(ValueError, match=r"bad\.jsonl:3: corrupted episode record"):
        read_records(path)
    path.write_text(good + "\n" + json.dumps({"episode_index": 1}) + "\n")
    with pytest.raises(ValueError, match=r"bad\.jsonl:2: .*missing keys"):
        read_records(path)
    d = _record(0).to_dict()
    d["bogus"] = 1
    path.write_text(json.dumps(d) + "\n")
    with pytest.raises(ValueError, match=r":1: .*unknown keys \['bogus'\]"):
        read_records(path)
    with pytest.raises(FileNotFoundError, match="records file not found"):
        read_records(tmp_path / "missing.jsonl")


def test_record_validation(tmp_path) -> None:
    d = _record(0).to_dict()
    with pytest.raises(ValueError, match=r"trajectory must have shape \(N, 3\)"):
        EpisodeRecord.from_dict({**d, "trajectory": [[0.0, 1.0]]})
    with pytest.raises(ValueError, match="estimated_trajectory has 1 poses"):
        EpisodeRecord.from_dict({**d, "estimated_trajectory": [[0.0, 1.0, 0.0]]})
    with pytest.raises(ValueError, match="goal"):
        EpisodeRecord.from_dict({**d, "goal": [1.0, 2.0, 3.0]})
    with pytest.raises(ValueError, match="NaN"):
        write_records(
            tmp_path / "nan.jsonl", [EpisodeRecord.from_dict({**d, "metrics": {"spl": np.nan}})]
        )


def test_csv_export(tmp_path) -> None:
    recs = [_record(i, spl=0.25 * i) for i in range(3)]
    path = records_to_csv(recs, tmp_path / "r.csv")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3
    assert list(rows[0])[:3] == ["episode_index", "episode_id", "scene_id"]
    assert [float(r["spl"]) for r in rows] == [0.0, 0.25, 0.5]
    assert rows[1]["agent"] == "expert" and rows[1]["seed"] == "1235"


def _rows() -> dict:
    rng = np.random.default_rng(0)
    a = [
        {"softspl": v, "spl": v / 2, "success": 1.0, "distance_to_goal": 1 - v}
        for v in rng.random(20)
    ]
    b = [
        {"softspl": v / 3, "spl": 0.0, "success": 0.0, "distance_to_goal": 2.0}
        for v in rng.random(20)
    ]
    return {"gt-localization": aggregate(a), "no-localization": aggregate(b)}


def test_format_table_markdown() -> None:
    rows = _rows()
    table = format_table(rows)
    lines = table.strip().splitlines()
    assert len(lines) == 4  # header, separator, 2 rows
    assert lines[0].split("|")[1].strip() == "Agent"
    assert "SoftSPL ↑" in lines[0] and "geo_d_T ↓" in lines[0]
    assert lines[0].index("SoftSPL") < lines[0].index("SPL ↑") < lines[0].index("Succ.")
    agg = rows["gt-localization"]["softspl"]
    half = (agg["high"] - agg["low"]) / 2
    assert f"{agg['mean']:.3f} ± {half:.3f}" in lines[2]
    assert lines[3].startswith("| no-localization")
    # constant metrics: zero-width CI
    assert "0.000 ± 0.000" in lines[3]
    interval = format_table(rows, metrics=["spl"], ci="interval", precision=2)
    spl = rows["gt-localization"]["spl"]
    assert f"{spl['mean']:.2f} [{spl['low']:.2f}, {spl['high']:.2f}]" in interval
    assert all(len(line) == len(lines[0]) for line in lines)  # aligned columns


def test_format_table_csv() -> None:
    rows = _rows()
    text = format_table(rows, metrics=("softspl", "spl"), fmt="csv")
    parsed = list(csv.DictReader(text.splitlines()))
    assert [r["agent"] for r in parsed] == ["gt-localization", "no-localization"]
    assert float(parsed[0]["softspl"]) == rows["gt-localization"]["softspl"]["mean"]
    assert float(parsed[0]["softspl_low"]) == rows["gt-localization"]["softspl"]["low"]
    assert parsed[1]["n"] == "20"


def test_format_table_errors() -> None:
    with pytest.raises(ValueError, match="fmt must be"):
        format_table(_rows(), fmt="latex")
    with pytest.raises(ValueError, match="ci must be"):
        format_table(_rows(), ci="sd")
    with pytest.raises(KeyError, match="has no metric 'collisions'"):
        format_table(_rows(), metrics=["collisions"])
    with pytest.raises(ValueError, match="at least one row"):
        format_table({})


def test_source_label_names_own_scenes_by_their_source(tmp_path):
    from sb3_egonav.evaluation.records import source_label
    from sb3_egonav.scenes import MeshScenes

    assert source_label(None, "val") == "val" and source_label({"width": 16}, "tiny") == "tiny"
    assert source_label({"episodes": str(tmp_path / "d" / "val.json.gz")}, "val") == "val.json.gz"
    assert source_label({"scenes": str(tmp_path / "my_scans") + "/"}, "val") == "my_scans"
    assert source_label({"scenes": [tmp_path / "a.glb", tmp_path / "b.obj"]}, "val") == "a.glb+b.obj"
    assert source_label({"scenes": MeshScenes(str(tmp_path / "flat_cm.obj"), scale=0.01)}, "val") == "flat_cm.obj"
    many = [f"s{i}.glb" for i in range(5)]
    assert source_label({"scenes": many}, "val") == "s0.glb+s1.glb+s2.glb+2 more"

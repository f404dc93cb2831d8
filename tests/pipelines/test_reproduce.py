"""The reproduction pipeline: sizes, argument errors, and an end-to-end smoke run (slow)."""

from __future__ import annotations

import pytest

from sb3_egonav.pipelines.reproduce import _POLICIES, _ROWS, SIZES, _odometer_spec, reproduce


def test_sizes_and_rows_are_consistent():
    assert {"smoke", "quick", "full"} <= set(SIZES)
    import inspect

    from sb3_contrib import RecurrentPPO

    ppo_args = set(inspect.signature(RecurrentPPO.__init__).parameters)
    for size in SIZES.values():
        assert size.critic_warmup_steps == 0 or size.critic_warmup_steps < size.ppo_timesteps
        assert {k for k, _ in size.ppo_overrides} <= ppo_args
    policies = {p[0] for p in _POLICIES}
    for rows in _ROWS.values():
        for _, agent, loc, odo, _ in rows:
            assert agent == "classic" or agent in policies
            assert loc in ("gt", "none", "dead_reckoning", "ego")
            assert (odo is None) == (loc != "ego")
            assert odo is None or odo.partition("+")[0] in ("noiseless", "noisy")
    # the paper's rows, plus the ones marked as going beyond it
    paper = {t: [r for r in rows if "beyond the paper" not in r[0]] for t, rows in _ROWS.items()}
    assert len(paper["noiseless"]) == 7 and len(paper["noisy"]) == 9
    assert all(r[3].endswith("+gicp") for rows in _ROWS.values() for r in rows if "beyond" in r[0])


def test_odometer_spec_of_a_row(tmp_path):
    odos = {"noisy": tmp_path / "noisy.pt"}
    assert _odometer_spec(odos, None) is None
    assert _odometer_spec(odos, "noisy") == str(tmp_path / "noisy.pt")
    assert _odometer_spec(odos, "noisy+gicp") == str(tmp_path / "noisy.pt") + "+gicp"


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown size"):
        reproduce(tmp_path, size="huge")
    with pytest.raises(ValueError, match="unknown table"):
        reproduce(tmp_path, size="smoke", tables=["nope"])


@pytest.mark.slow
def test_smoke_run_writes_both_tables_and_resumes(tmp_path):
    out = tmp_path / "repro"
    tables = reproduce(out, size="smoke", n_workers=1, progress=False)
    assert set(tables) == {"noiseless", "noisy"}
    for name in ("noiseless", "noisy"):
        md = (out / f"table_{name}.md").read_text()
        assert "GT-localization" in md and "SoftSPL" in md
        assert (out / f"table_{name}.csv").exists()
    # a second call reuses every artifact and gives the same tables
    again = reproduce(out, size="smoke", n_workers=1, progress=False)
    assert again == tables

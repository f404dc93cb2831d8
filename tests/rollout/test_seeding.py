"""The rollout engine's one seeding rule, against SeedSequence computed here, and the seeds the
clients have always used (which must not change)."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_egonav.rollout.seeding import agent_seed, derive_seed, episode_seed


def _word(*entropy: int) -> int:
    return int(np.random.SeedSequence(list(entropy)).generate_state(1, dtype=np.uint32)[0])


@pytest.mark.parametrize("seed", [0, 1, 7, 2**31 + 5])
def test_derive_seed_is_the_first_word_of_the_seed_sequence(seed: int) -> None:
    for key in [(0,), (3,), (1, 2, 3), ()]:
        assert derive_seed(seed, key) == _word(seed, *key)
    assert episode_seed(seed, 4) == derive_seed(seed, (4,)) == _word(seed, 4)
    assert agent_seed(seed, 4) == _word(seed, 4, 1)


def test_seeds_differ_by_key_and_stream() -> None:
    seeds = {derive_seed(0, (i,)) for i in range(200)} | {agent_seed(0, i) for i in range(200)}
    assert len(seeds) == 400
    assert all(0 <= s < 2**32 for s in seeds)


def test_egomotion_shard_seeds_are_unchanged() -> None:
    """The collection's shard streams, as it always computed them (split codes 1, 2, 3)."""
    from sb3_egonav.pipelines.collect import _SPLIT_CODE

    assert _SPLIT_CODE == {"train": 1, "val-seen": 2, "val-unseen": 3}
    for seed, code, scene, part in [(5, 1, 0, 0), (5, 1, 1, 1), (0, 3, 12, 0)]:
        legacy = int(np.random.SeedSequence([seed, code, scene, part]).generate_state(1)[0])
        assert derive_seed(seed, (code, scene, part)) == legacy


def test_negative_seeds_are_refused() -> None:
    with pytest.raises(ValueError, match=">= 0"):
        derive_seed(-1, (0,))
    with pytest.raises(ValueError, match=">= 0"):
        derive_seed(0, (2, -3))
    with pytest.raises(ValueError, match=">= 0"):
        episode_seed(0, -1)

"""Gymnasium registration of the `sb3_egonav/...` ids (lazy entry points, fresh processes)."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium

import sb3_egonav
from sb3_egonav.envs import ENV_IDS
from sb3_egonav.make import register_envs


def test_ids_registered_with_presets():
    assert set(ENV_IDS) == {
        "sb3_egonav/PointNav-v0", "sb3_egonav/PointNavNoisy-v0",
        "sb3_egonav/PointNavChallenge2020-v0", "sb3_egonav/PointNavChallenge2021-v0",
    }
    assert sb3_egonav.ENV_IDS is ENV_IDS
    for env_id, preset in ENV_IDS.items():
        spec = gymnasium.spec(env_id)
        assert spec.kwargs["preset"] == preset
        assert spec.max_episode_steps == 500
        assert spec.entry_point == "sb3_egonav.make:make_env"  # lazy: a string
    assert set(ENV_IDS.values()) == set(sb3_egonav.presets)


def test_register_is_idempotent():
    before = dict(gymnasium.registry)
    register_envs()
    register_envs()
    assert dict(gymnasium.registry).keys() == before.keys()


def test_registration_in_fresh_subprocess():
    code = (
        "import gymnasium; env = gymnasium.make('sb3_egonav:sb3_egonav/PointNav-v0', split='tiny', "
        "width=16, height=16); obs, _ = env.reset(seed=0); print('OK', obs['depth'].shape); env.close()"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180,
                          env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "OK (1, 16, 16)" in proc.stdout

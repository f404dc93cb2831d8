"""Moved names keep working for one release: each old name warns, naming the new place, and gives
the very object the new name gives."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

MOVED = [  # (old module, name, new module, new name)
    ("sb3_egonav.envs.factory", "make_env", "sb3_egonav.make", "make_env"),
    ("sb3_egonav.envs", "make_vec_env", "sb3_egonav.make", "make_vec_env"),
    ("sb3_egonav.envs", "register_envs", "sb3_egonav.make", "register_envs"),
    ("sb3_egonav.policies.train", "train_policy", "sb3_egonav.pipelines.train_policy", "train_policy"),
    ("sb3_egonav.policies", "train_policy", "sb3_egonav.pipelines.train_policy", "train_policy"),
    ("sb3_egonav.policies.bc", "behaviour_cloning", "sb3_egonav.pipelines.bc", "behaviour_cloning"),
    ("sb3_egonav.policies", "behaviour_cloning", "sb3_egonav.pipelines.bc", "behaviour_cloning"),
    ("sb3_egonav.odometry.collect", "collect_egomotion", "sb3_egonav.pipelines.collect", "collect_egomotion"),
    ("sb3_egonav.odometry", "collect_splits", "sb3_egonav.pipelines.collect", "collect_splits"),
    ("sb3_egonav.odometry.train", "train_odometer", "sb3_egonav.pipelines.train_odometer", "train_odometer"),
    ("sb3_egonav.odometry.evaluate", "odometry_drift", "sb3_egonav.evaluation.odometry", "odometry_drift"),
    ("sb3_egonav.odometry", "evaluate_odometer", "sb3_egonav.evaluation.odometry", "evaluate_odometer"),
    ("sb3_egonav.evaluation.reproduce", "reproduce", "sb3_egonav.pipelines.reproduce", "reproduce"),
    ("sb3_egonav.agents.classic.geometric_odometry", "GeometricOdometer", "sb3_egonav.odometry.geometric",
     "GeometricOdometer"),
    ("sb3_egonav.pretrained", "load_pretrained", "sb3_egonav.rollout.models", "load_pretrained"),
    ("sb3_egonav.console", "silence_pybullet_banner", "sb3_egonav.sim.world", "import_pybullet"),
    ("sb3_egonav.pipelines.bc", "collect_parallel", "sb3_egonav.pipelines.bc", "_collect_parallel"),
]


@pytest.mark.parametrize("old, name, new, new_name", MOVED, ids=[f"{m}.{n}" for m, n, _, _ in MOVED])
def test_old_names_warn_and_give_the_new_objects(old: str, name: str, new: str, new_name: str) -> None:
    module = importlib.import_module(old)
    with pytest.warns(DeprecationWarning, match=rf"{new}\.{new_name}"):
        obj = getattr(module, name)
    assert obj is getattr(importlib.import_module(new), new_name)


def test_unknown_names_still_raise_attribute_error() -> None:
    import sb3_egonav.policies.train as old

    with pytest.raises(AttributeError):
        old.no_such_name  # noqa: B018


def test_an_old_module_run_as_a_script_says_where_its_command_line_is() -> None:
    out = subprocess.run([sys.executable, "-m", "sb3_egonav.odometry.collect"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode != 0 and "sb3-egonav" in out.stderr, out.stderr

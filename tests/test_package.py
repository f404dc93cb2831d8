"""The package: a light import, version, preset listing."""

from __future__ import annotations

import json
import subprocess
import sys

import sb3_egonav


def test_import_is_light():
    code = (
        "import sys, json, sb3_egonav; "
        "print(json.dumps(sorted(m for m in ('torch', 'pybullet', 'stable_baselines3', 'sb3_contrib') "
        "if m in sys.modules)))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    heavy = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "torch" not in heavy and "pybullet" not in heavy, heavy


def test_version():
    v = sb3_egonav.__version__
    assert isinstance(v, str)
    parts = v.split(".")
    assert len(parts) >= 3 and all(p.isdigit() for p in parts[:2])


def test_presets_listing():
    assert set(sb3_egonav.presets) == {"habitat2019", "noisy", "challenge2020", "challenge2021"}
    for name, preset in sb3_egonav.presets.items():
        assert preset.name == name and str(preset) == preset.description
        assert len(preset.description) > 20 and "\n" not in preset.description, name
        assert preset.config().preset == name
        assert preset.config(width=32).width == 32


def test_lazy_attributes():
    assert callable(sb3_egonav.make_env) and callable(sb3_egonav.make_vec_env)
    assert "make_env" in dir(sb3_egonav)
    try:
        sb3_egonav.not_a_thing  # noqa: B018
    except AttributeError as exc:
        assert "not_a_thing" in str(exc)
    else:  # pragma: no cover
        raise AssertionError("unknown attribute did not raise")

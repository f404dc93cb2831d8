"""The documentation: the Sphinx site builds with warnings as errors, docstring examples run.

The build is nitpicky (``docs/conf.py``): a reference to a name that does not exist, a page
that is not there, or malformed reST in a public docstring fails it.
"""

from __future__ import annotations

import doctest
import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"

#: Subpackages whose exports the API reference documents (``automodule`` reads ``__all__``
#: through ``dir()``, so a lazily imported name missing from ``dir()`` silently drops out).
DOCUMENTED_PACKAGES = (
    "sb3_egonav",
    "sb3_egonav.envs",
    "sb3_egonav.wrappers",
    "sb3_egonav.odometry",
    "sb3_egonav.pretrained",
    "sb3_egonav.policies",
    "sb3_egonav.agents",
    "sb3_egonav.rollout",
    "sb3_egonav.evaluation",
    "sb3_egonav.scenes",
    "sb3_egonav.tasks",
)


def test_docs_build_without_warnings(tmp_path: Path) -> None:
    pytest.importorskip("sphinx", reason="sphinx is not installed (pip install -e '.[docs]')")
    out = tmp_path / "html"
    cmd = [
        sys.executable, "-m", "sphinx", "-W", "--keep-going", "-E", "-q", "-b", "html",
        "-d", str(tmp_path / "doctrees"), str(DOCS), str(out),
    ]
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"sphinx-build failed:\n{proc.stdout}\n{proc.stderr}"
    pages = {p.relative_to(out).as_posix() for p in out.rglob("*.html")}
    for page in (
        "index.html", "getting_started.html", "environment.html", "localization.html",
        "training.html", "evaluation.html", "scenes.html", "scaling.html", "results.html",
        "changelog.html", "api/package.html", "api/odometry.html",
    ):
        assert page in pages, f"{page} missing from the built docs ({sorted(pages)})"
    # the reference is generated from the docstrings: public names have entries
    api = (out / "api" / "package.html").read_text()
    for name in ("sb3_egonav.make_env", "sb3_egonav.evaluate", "sb3_egonav.swap_odometer"):
        assert f'id="{name}"' in api, f"{name} has no entry in the API reference"
    odometry = (out / "api" / "odometry.html").read_text()
    assert 'id="sb3_egonav.odometry.Odometer.predict"' in odometry


@pytest.mark.parametrize("name", DOCUMENTED_PACKAGES)
def test_exports_are_listed_by_dir(name: str) -> None:
    module = importlib.import_module(name)
    exported = set(getattr(module, "__all__", ()))
    assert exported, f"{name} has no __all__"
    missing = sorted(exported - set(dir(module)))
    assert not missing, f"{name}: exported but not in dir(): {missing}"


def _modules_with_examples() -> list[str]:
    names = []
    for path in sorted((ROOT / "sb3_egonav").rglob("*.py")):
        if ">>>" in path.read_text(encoding="utf-8"):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            names.append(".".join(parts))
    return names


@pytest.mark.parametrize("name", _modules_with_examples())
def test_docstring_examples(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"

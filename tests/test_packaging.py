"""Release readiness: the sdist and wheel build cleanly, and the wheel installs and runs.

The wheel is built from the sdist (``python -m build``), so a file missing from the sdist fails
too. It is installed into a fresh virtual environment that sees this interpreter's
site-packages for the dependencies (nothing is downloaded), and smoke-tested there from a
folder outside the checkout: ``sb3-egonav --version`` and a two-episode demo with the bundled
models.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest

import sb3_egonav

ROOT = Path(__file__).resolve().parent.parent


def _run(cmd: list[str], cwd: Path, timeout: float, env: dict[str, str] | None = None) -> str:
    proc = subprocess.run(
        cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    out = f"$ {' '.join(cmd)}\n{proc.stdout}\n{proc.stderr}"
    assert proc.returncode == 0, out
    return out


@pytest.fixture(scope="module")
def dists(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    """The sdist and the wheel built from this checkout, and the build's log."""
    pytest.importorskip("build", reason="the 'build' package is not installed (pip install -e '.[test]')")
    out = tmp_path_factory.mktemp("dist")
    # --no-isolation: build with the installed setuptools instead of downloading one
    log = _run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(ROOT)],
               cwd=ROOT, timeout=300)
    (sdist,) = out.glob("sb3_egonav-*.tar.gz")
    (wheel,) = out.glob("sb3_egonav-*.whl")
    return sdist, wheel, log


def test_build_has_no_packaging_warnings(dists: tuple[Path, Path, str]) -> None:
    sdist, wheel, log = dists
    assert f"sb3_egonav-{sb3_egonav.__version__}" in wheel.name
    assert "is absent from the `packages` configuration" not in log, log
    assert "BuildBackendWarning" not in log, log


def test_wheel_contents(dists: tuple[Path, Path, str]) -> None:
    _, wheel, _ = dists
    names = zipfile.ZipFile(wheel).namelist()
    assert any(n.startswith("sb3_egonav/data/episodes/") and n.endswith(".json.gz") for n in names)
    for model in ("MODELS.json", "odometer_noisy.pt", "ego_policy.zip"):
        assert f"sb3_egonav/pretrained/{model}" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE")
               for n in names), "the LICENSE is not in the wheel"
    assert not [n for n in names if "__pycache__" in n or n.startswith(("tests/", "docs/"))]


def test_sdist_contents(dists: tuple[Path, Path, str]) -> None:
    sdist, _, _ = dists
    with tarfile.open(sdist) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    for path in ("LICENSE", "CHANGELOG.md", "README.md", "setup.cfg", "pyproject.toml",
                 "docs/conf.py", "docs/index.md", "sb3_egonav/__init__.py",
                 "sb3_egonav/pretrained/MODELS.json"):
        assert path in names, f"{path} is missing from the sdist"
    assert not [n for n in names if n.startswith("docs/_build")]


def test_wheel_installs_and_runs(dists: tuple[Path, Path, str], tmp_path: Path) -> None:
    _, wheel, _ = dists
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp_path, timeout=120)
    python = venv / ("Scripts" if os.name == "nt" else "bin") / "python"
    # the fresh environment gets its dependencies from this one's site-packages; a path
    # listed in a .pth file is appended after the environment's own site-packages, and the
    # .pth files there (this checkout's editable install) are not processed
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     cwd=tmp_path, timeout=60).split("\n")[1].strip())
    paths = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "_deps_from_test_env.pth").write_text("\n".join(sorted(paths)) + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
          "--no-index", "--ignore-installed", "--no-compile", str(wheel)], cwd=tmp_path, timeout=300)

    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["MPLBACKEND"] = "Agg"
    work = tmp_path / "work"  # outside the checkout, so the checkout cannot be imported
    work.mkdir()
    where = _run([str(python), "-c", "import sb3_egonav; print(sb3_egonav.__file__)"],
                 cwd=work, timeout=60, env=env)
    assert str(site) in where, f"sb3_egonav was not imported from the installed wheel:\n{where}"

    script = python.parent / "sb3-egonav"
    version = _run([str(script), "--version"], cwd=work, timeout=60, env=env)
    assert f"sb3_egonav {sb3_egonav.__version__}" in version

    demo = _run([str(script), "demo", "--episodes", "2", "--no-video", "--workers", "1",
                 "--out", str(work / "demo")], cwd=work, timeout=600, env=env)
    assert "SoftSPL" in demo and "| 2 |" in demo, demo
    assert (work / "demo" / "records.jsonl").read_text().count("\n") == 2
    assert (work / "demo" / "trajectory.png").stat().st_size > 0

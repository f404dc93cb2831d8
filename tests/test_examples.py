"""The example notebooks run top to bottom (with nbclient) and print what they promise.

Each notebook is executed in a fresh temporary working directory by a kernel running this
interpreter (a kernel spec written to a temporary folder, so the test does not depend on which
``python`` is first on ``PATH``), with ``SB3_EGONAV_CACHE`` set and matplotlib's headless inline
backend (Agg rendering, figures captured as PNG outputs; plain ``Agg`` would drop them). The
notebooks in the repository must stay clean: no outputs, no execution counts.
"""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
KERNEL_NAME = "sb3-egonav-examples"
#: Seconds one cell may run (the notebooks take well under a minute in all).
CELL_TIMEOUT = 240


@pytest.fixture(scope="module")
def kernel_spec_manager(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    """A kernel spec manager that knows one kernel: ``python -m ipykernel`` of this interpreter."""
    from jupyter_client.kernelspec import KernelSpecManager

    kernels = tmp_path_factory.mktemp("kernels")
    spec_dir = kernels / KERNEL_NAME
    spec_dir.mkdir()
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "sb3_egonav examples",
        "language": "python",
    }
    (spec_dir / "kernel.json").write_text(json.dumps(spec))
    yield KernelSpecManager(kernel_dirs=[str(kernels)])


@pytest.fixture
def kernel_env(monkeypatch: pytest.MonkeyPatch) -> None:
    """Environment of the kernel (it inherits this process's): headless plots, a shared cache."""
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    cache = os.environ.get("SB3_EGONAV_CACHE") or str(ROOT / ".pytest_cache" / "sb3_egonav_cache")
    monkeypatch.setenv("SB3_EGONAV_CACHE", cache)
    # the notebooks' subprocesses (the zoo) import the checkout even when it is not installed
    path = os.environ.get("PYTHONPATH")
    monkeypatch.setenv("PYTHONPATH", str(ROOT) if not path else str(ROOT) + os.pathsep + path)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("TQDM_DISABLE", "1")


def _execute(name: str, workdir: Path, ksm: object) -> object:
    """Execute ``examples/<name>`` in ``workdir``; the executed notebook."""
    from jupyter_client.manager import KernelManager

    book = nbformat.read(EXAMPLES / name, as_version=4)
    km = KernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=ksm)
    client = nbclient.NotebookClient(
        book, km=km, timeout=CELL_TIMEOUT, kernel_name=KERNEL_NAME,
        resources={"metadata": {"path": str(workdir)}},
    )
    before = sorted(EXAMPLES.rglob("*"))
    client.execute()  # raises CellExecutionError on the first failing cell
    assert sorted(EXAMPLES.rglob("*")) == before, f"{name} wrote files into the repository"
    return book


def _text(book: object) -> str:
    """Everything the notebook's code cells printed (streams and plain-text results)."""
    parts: list[str] = []
    for cell in book.cells:  # type: ignore[attr-defined]
        if cell.cell_type != "code":
            continue
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream":
                parts.append(out.get("text", ""))
            elif "data" in out:
                parts.append(out["data"].get("text/plain", ""))
    return "".join(parts)


def _images(book: object) -> int:
    """Number of PNG images the notebook displayed."""
    return sum(
        "image/png" in out.get("data", {})
        for cell in book.cells  # type: ignore[attr-defined]
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
    )


def _errors(book: object) -> list[str]:
    """Error outputs of the executed notebook (nbclient raises on them; kept as a check)."""
    return [
        f"{out.get('ename')}: {out.get('evalue')}"
        for cell in book.cells  # type: ignore[attr-defined]
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
        if out.get("output_type") == "error"
    ]


NOTEBOOKS = ["01_quickstart.ipynb", "02_train_odometer.ipynb", "03_hot_swap.ipynb", "04_rl_zoo.ipynb"]


def test_notebooks_are_listed_and_clean() -> None:
    assert sorted(p.name for p in EXAMPLES.glob("*.ipynb")) == NOTEBOOKS
    readme = (EXAMPLES / "README.md").read_text()
    for name in NOTEBOOKS:
        assert name in readme, f"{name} is not listed in examples/README.md"
        book = nbformat.read(EXAMPLES / name, as_version=4)
        nbformat.validate(book)
        for cell in book.cells:
            if cell.cell_type == "code":
                assert cell.execution_count is None and not cell.outputs, f"{name} has outputs"


def test_quickstart(tmp_path: Path, kernel_spec_manager: object, kernel_env: None) -> None:
    book = _execute("01_quickstart.ipynb", tmp_path, kernel_spec_manager)
    text = _text(book)
    assert not _errors(book)
    for preset in ("habitat2019", "noisy", "challenge2020", "challenge2021"):
        assert preset in text
    assert "obs['depth']: shape (1, 64, 64), dtype float32" in text
    # the side-by-side metrics: the expert succeeds on every episode, the random agent never stops
    lines = {line.split()[0]: line.split()[1:] for line in text.splitlines()
             if line.split() and line.split()[0] in ("success", "spl", "softspl")}
    assert float(lines["success"][0]) == 1.0 and float(lines["success"][1]) == 0.0
    assert float(lines["softspl"][0]) > float(lines["softspl"][1])
    assert "| Agent" in text and "SoftSPL" in text  # the evaluation table
    assert "frame (" in text and _images(book) >= 1


def test_train_odometer(tmp_path: Path, kernel_spec_manager: object, kernel_env: None) -> None:
    book = _execute("02_train_odometer.ipynb", tmp_path, kernel_spec_manager)
    text = _text(book)
    assert not _errors(book)
    assert "train pairs: 450" in text
    assert "Odometer(model='paper', 40x40 depth" in text
    for split in ("val-seen", "val-unseen"):  # a row of per-step errors per split and estimator
        for estimator in ("odometer", "dead reckoning"):
            assert re.search(rf"^{split} +{estimator}( +[0-9.]+){{3}}$", text, re.M), (split, estimator)
    assert "final position error, ego" in text and "final position error, dead_reckoning" in text
    assert _images(book) >= 1
    work = tmp_path / "egonav_examples" / "02_train_odometer"
    assert (work / "vo_noisy.pt").is_file() and (work / "vo_errors.png").stat().st_size > 1000


def test_hot_swap(tmp_path: Path, kernel_spec_manager: object, kernel_env: None) -> None:
    book = _execute("03_hot_swap.ipynb", tmp_path, kernel_spec_manager)
    text = _text(book)
    assert not _errors(book)
    # both tables (evaluate, then the live VecEnv swap) have a row per odometer
    assert text.count("| old odometer (noiseless)") == 2
    assert text.count("| re-trained odometer (noisy)") == 2
    assert "| re-trained odometer + walls" in text
    assert "| GT localization" in text
    assert "swapped the odometer of 1 env(s)" in text
    assert "final localization error" in text
    assert (tmp_path / "egonav_examples" / "03_hot_swap" / "policy_noiseless_vo.zip").is_file()


def test_rl_zoo(tmp_path: Path, kernel_spec_manager: object, kernel_env: None) -> None:
    book = _execute("04_rl_zoo.ipynb", tmp_path, kernel_spec_manager)
    text = _text(book)
    assert not _errors(book)
    assert "saved model:" in text and "RecurrentPPO EgoNavLstmPolicy" in text
    assert re.search(r"^\d+ steps, first actions \[", text, re.M) and "'softspl':" in text
    assert "| zoo ppo_lstm (256 steps)" in text
    saved = list((tmp_path / "egonav_examples" / "04_rl_zoo" / "logs").rglob("*.zip"))
    assert saved, "the zoo saved no model under the working directory"

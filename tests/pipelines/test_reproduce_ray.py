"""The reproduction's stages as Ray tasks, end to end at a tiny size on a local Ray instance of 2
CPUs (127.0.0.1, started and shut down here): the tables and artifacts of the local backend, a
resumed run that keeps the finished stages, and a failing stage that names itself."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
import torch

from sb3_egonav.envs.ray_vec_env import ray_available
from sb3_egonav.pipelines import reproduce as module
from sb3_egonav.pipelines.ray_stages import StageError
from tests.pipelines.reproduce_tiny import KW, patch

pytestmark = pytest.mark.skipif(not ray_available(), reason='the Ray backend is an optional extra: pip install -e ".[ray]"')
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module", autouse=True)
def tiny_size():
    with pytest.MonkeyPatch.context() as mp:
        patch(mp)
        yield


@pytest.fixture(scope="module")
def local_run(tmp_path_factory, tiny_size) -> tuple[Path, dict[str, str]]:
    out = tmp_path_factory.mktemp("local")
    return out, module.reproduce(out, **KW)


@pytest.fixture(scope="module")
def ray_run(tmp_path_factory, tiny_size, local_ray) -> tuple[Path, dict[str, str]]:
    out = tmp_path_factory.mktemp("ray")
    return out, module.reproduce(out, backend="ray", **KW)


def _odometer_weights(path: Path) -> str:
    import torch

    state = torch.load(path, map_location="cpu", weights_only=False)["state_dict"]
    return hashlib.sha256(b"".join(state[k].numpy().tobytes() for k in sorted(state))).hexdigest()


def _policy_weights(path: Path) -> bytes:
    with zipfile.ZipFile(path) as z:
        return z.read("policy.pth")


def _artifacts(out: Path) -> dict[str, object]:
    """What the stages made: weights, records and aggregates (with the folder's own path, which
    the records name in their odometer, left out)."""
    arts: dict[str, object] = {f"odometer {p.stem}": _odometer_weights(p) for p in (out / "odometers").glob("[!.]*.pt")}
    arts.update({f"policy {p.parent.name}": _policy_weights(p) for p in (out / "policies").glob("[!.]*/final_model.zip")})
    rows = out / "eval" / "noiseless"
    arts.update({f"eval {p.name}": p.read_bytes().replace(str(out).encode(), b"OUT")
                 for p in (rows.iterdir() if rows.is_dir() else ())})
    return arts


def _mtimes(out: Path, pattern: str) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in out.glob(pattern) if p.is_file()}


def test_ray_stages_give_the_local_tables_and_artifacts(local_run, ray_run) -> None:
    (local_out, local_tables), (ray_out, ray_tables) = local_run, ray_run
    assert ray_tables == local_tables and "ego-localization" in ray_tables["noiseless"]
    assert (ray_out / "table_noiseless.csv").read_text() == (local_out / "table_noiseless.csv").read_text()
    local, remote = _artifacts(local_out), _artifacts(ray_out)
    assert sorted(remote) == sorted(local) and len(remote) == 2 + 3 + 6
    for key in local:
        assert remote[key] == local[key], key
    # no temporary name is left behind, and the stages' times are kept as the local ones are
    assert not list(ray_out.glob("*/.*partial*"))
    assert "policy ego" in (ray_out / "timings.json").read_text()


def test_an_interrupted_run_resumes_from_the_finished_stages(ray_run, tmp_path) -> None:
    done, tables = ray_run
    out = tmp_path / "resumed"
    shutil.copytree(done, out)  # copies keep the mtimes
    # interrupted after the noiseless odometer: the noisy one half-written under its temporary
    # name, a policy stopped while saving (a truncated final model under its temporary name), no
    # other policy and no row yet
    (out / "odometers" / "noisy.pt").rename(out / "odometers" / ".noisy.partial.pt")
    (out / "odometers" / ".noisy.partial.pt").write_bytes(b"half")
    shutil.rmtree(out / "policies")
    shutil.rmtree(out / "eval")
    half = out / "policies" / ".gt.partial" / "final_model.zip"
    half.parent.mkdir(parents=True)
    half.write_bytes((done / "policies" / "gt" / "final_model.zip").read_bytes()[:1000])
    # (the collection of the noisy odometer's stage finds its shards and only rewrites the manifest)
    kept = _mtimes(out, "odometers/noiseless.pt") | _mtimes(out, "egomotion/**/*.npz")
    assert len(kept) > 2
    assert module.reproduce(out, backend="ray", **KW) == tables
    assert _mtimes(out, "odometers/noiseless.pt") | _mtimes(out, "egomotion/**/*.npz") == kept  # not run again
    assert not list(out.glob("*/.*partial*"))
    remote = _artifacts(out)
    for key, value in _artifacts(done).items():
        assert remote[key] == value, key
    # a run with everything there runs nothing and leaves every artifact as it is
    before = {d: _mtimes(out, f"{d}/**/*") for d in ("egomotion", "odometers", "policies", "eval")}
    assert module.reproduce(out, backend="ray", **KW) == tables
    assert {d: _mtimes(out, f"{d}/**/*") for d in before} == before


def _running_stages() -> list[int]:
    """The processes running a stage's task now (Ray titles a worker with its task's name)."""
    pids = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            if Path("/proc", pid, "cmdline").read_bytes().startswith((b"ray::odometer ", b"ray::policy ", b"ray::eval ")):
                pids.append(int(pid))
        except OSError:
            pass
    return pids


def _wait(condition, timeout_s: float, what: str) -> None:
    """Poll ``condition``; the deadline only guards against a hang (a busy machine runs slower)."""
    deadline = time.time() + timeout_s
    while not condition():
        assert time.time() < deadline, f"waited {timeout_s} s for {what}"
        time.sleep(0.2)


def test_a_killed_run_resumes_after_its_odometers(ray_run, local_ray, tmp_path) -> None:
    """The driver killed once the odometers are written (its policies' tasks then die with it)."""
    done, tables = ray_run
    out = tmp_path / "killed"
    address = local_ray.get_runtime_context().gcs_address
    threads = str(torch.get_num_threads())  # this process's, which the reference run trained with
    driver = subprocess.Popen([sys.executable, "-m", "tests.pipelines.reproduce_tiny", str(out), address, threads], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait(lambda: all((out / "odometers" / f"{s}.pt").exists() for s in ("noiseless", "noisy")), 900,
              "the odometers")
        _wait(_running_stages, 120, "the policies' tasks")
    finally:
        driver.send_signal(signal.SIGKILL)
        driver.wait()
    _wait(lambda: not _running_stages(), 120, "Ray to end the killed driver's tasks")
    odometers = _mtimes(out, "odometers/*.pt")
    # killed before the end: some of the reference run's artifacts are still to be made (which ones
    # depends on how far the tasks got before the kill, so none in particular is named)
    assert set(_artifacts(done)) - set(_artifacts(out))
    assert module.reproduce(out, backend="ray", **KW) == tables
    assert _mtimes(out, "odometers/*.pt") == odometers
    remote = _artifacts(out)
    for key, value in _artifacts(done).items():
        assert remote[key] == value, key


def test_a_failing_stage_names_itself_and_the_others_are_kept(ray_run, tmp_path, monkeypatch) -> None:
    done, _ = ray_run
    out = tmp_path / "failing"
    shutil.copytree(done, out)
    shutil.rmtree(out / "policies")
    shutil.rmtree(out / "eval")
    odometers = _mtimes(out, "odometers/*.pt")
    broken = [spec if spec[0] != "gt" else ("gt", "habitat2019", "bogus", None, None) for spec in module._POLICIES]
    monkeypatch.setattr(module, "_POLICIES", tuple(broken))
    with pytest.raises(StageError) as info:
        module.reproduce(out, backend="ray", **KW)
    message = str(info.value)
    assert "stage 'policy gt' failed: ValueError" in message and "bogus" in message
    assert "stage 'eval noiseless: GT-localization' not run: it needs 'policy gt'" in message
    assert set(info.value.failed) == {"policy gt"}
    # the stages that did not need it ran, and stay
    assert (out / "policies" / "none" / "final_model.zip").exists()
    assert (out / "policies" / "ego" / "final_model.zip").exists()
    assert not (out / "policies" / "gt").exists()
    assert (out / "eval" / "noiseless" / "ego_localization.json").exists()
    assert _mtimes(out, "odometers/*.pt") == odometers

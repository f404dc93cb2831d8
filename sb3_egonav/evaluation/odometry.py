"""Evaluate odometers: per-step errors on the egomotion val splits and drift along episodes.

* :func:`evaluate_odometer` — smooth-L1 (metres / radians, as the paper reports) on
  ``val-seen`` and ``val-unseen``, per-component absolute errors (x, y, z, yaw; mean, median,
  p95), the same on collision steps against dead reckoning, and optional error histograms (the
  paper's supplementary figure).
* :func:`odometry_drift` — integrated position and heading error along whole expert episodes,
  for the odometer and for dead reckoning on the same episodes.

Command line::

    sb3-egonav evaluate-odometer ODOMETER.pt DATASET_DIR --plot errors.png
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav.actions import STOP
from sb3_egonav.geometry import compose, egomotion, wrap_angle
from sb3_egonav.make import make_env, with_odometer_camera
from sb3_egonav.odometry.base import odometer_contract, odometer_view
from sb3_egonav.odometry.dataset import EgomotionDataset
from sb3_egonav.odometry.odometer import DeadReckoningOdometer, Odometer
from sb3_egonav.odometry.spec import nominal_motion, resolve_odometer
from sb3_egonav.pretrained import resolve_spec
from sb3_egonav.rollout.agents import make_runner
from sb3_egonav.rollout.loop import Step, play_episode

__all__ = ["evaluate_odometer", "odometry_drift", "plot_errors"]

COMPONENTS = ("x", "y", "z", "yaw")


def _smooth_l1(err: np.ndarray) -> float:
    a = np.abs(err)
    return float(np.where(a < 1.0, 0.5 * a**2, a - 0.5).mean()) if a.size else float("nan")


def _stats(err: np.ndarray) -> dict[str, Any]:
    a = np.abs(err)
    out: dict[str, Any] = {"n": int(len(a))}
    for i, c in enumerate(COMPONENTS):
        col = a[:, i] if len(a) else np.zeros(0)
        out[f"mae_{c}"] = float(col.mean()) if col.size else float("nan")
        out[f"median_{c}"] = float(np.median(col)) if col.size else float("nan")
        out[f"p95_{c}"] = float(np.percentile(col, 95)) if col.size else float("nan")
    out["mae_translation"] = float(np.linalg.norm(err[:, :3], axis=1).mean()) if len(a) else float("nan")
    return out


def _network_file(spec: str | Path) -> Path:
    """The checkpoint file of a plain odometer network (a path or ``"pretrained:<name>"``)."""
    text = str(spec)
    if "+" in Path(text).name and not Path(text).is_file():
        raise ValueError(
            f"per-step errors need an odometer network, not the composite {text!r}: its corrections "
            "(+gicp, +keyframe, +manhattan) need whole episodes; measure it by drift (--drift-preset)"
        )
    return resolve_spec(text, kind="odometer")


def evaluate_odometer(
    odometer: Odometer | str | Path,
    dataset_dir: str | Path,
    splits: Sequence[str] = ("val-seen", "val-unseen"),
    batch_size: int = 256,
    plot_path: str | Path | None = None,
    device: str = "cpu",
    return_errors: bool = False,
) -> dict[str, Any]:
    """Per-step accuracy of an odometer on egomotion dataset splits.

    Args:
        odometer: An :class:`Odometer`, a checkpoint path or ``"pretrained:<name>"`` (a
            network: composites such as ``"+manhattan"`` need whole episodes, see
            :func:`odometry_drift`).
        dataset_dir: Egomotion dataset root.
        splits: Splits to evaluate (missing ones are skipped).
        batch_size: Inference batch size.
        plot_path: Write the per-component error histograms of the last split here.
        device: Device for a checkpoint path.
        return_errors: Also return the raw ``(N, 4)`` signed error arrays (key ``"errors"``).

    Returns:
        ``{split: {"smooth_l1", "n", "mae_x", ..., "collision": {...}, "dead_reckoning":
        {...}, "dead_reckoning_collision": {...}}}``; errors in metres and radians.
    """
    odo = odometer if isinstance(odometer, Odometer) else Odometer.load(_network_file(odometer), device=device)
    channels = odo.channels
    results: dict[str, Any] = {}
    last_err = None
    for split in splits:
        if not (Path(dataset_dir) / split / "manifest.json").is_file():
            continue
        data = EgomotionDataset(dataset_dir, split, channels=channels)
        preds = np.empty((len(data), 4))
        for s in range(0, len(data), batch_size):
            idx = np.arange(s, min(len(data), s + batch_size))
            b = data.get_batch(idx)
            preds[idx] = odo.predict_inputs(b["x"], b["action"])
        y = data.egomotion.astype(np.float64)
        err = preds - y
        fwd, turn = data.nominal_motion
        dr = DeadReckoningOdometer(fwd, turn)
        dr_pred = np.stack([dr.motion(int(a)) for a in data.actions]) if len(data) else np.zeros((0, 4))
        dr_err = dr_pred - y
        col = data.collided
        res = {"smooth_l1": _smooth_l1(err), **_stats(err)}
        res["collision"] = _stats(err[col])
        res["dead_reckoning"] = {"smooth_l1": _smooth_l1(dr_err), **_stats(dr_err)}
        res["dead_reckoning_collision"] = _stats(dr_err[col])
        res["action_distribution"] = data.action_distribution()
        if return_errors:
            res["errors"] = err
        results[split] = res
        last_err = err
    if not results:
        raise FileNotFoundError(f"none of the splits {list(splits)} exist in {dataset_dir}")
    if plot_path is not None and last_err is not None:
        plot_errors(last_err, plot_path, title=f"egomotion errors ({list(results)[-1]})")
    return results


def plot_errors(errors: np.ndarray, path: str | Path, title: str = "egomotion errors") -> Path:
    """Histograms of the per-component errors (x, y, z in cm, yaw in degrees), written to ``path``.

    Uses ``sb3_egonav.evaluation.plots.plot_error_histograms`` when available.
    """
    try:
        from sb3_egonav.evaluation.plots import plot_error_histograms  # type: ignore[attr-defined]
    except (ImportError, AttributeError):
        plot_error_histograms = None
    path = Path(path)
    err = np.asarray(errors, dtype=np.float64)
    if plot_error_histograms is not None:
        panels = {
            "x (cm)": err[:, 0] * 100.0,
            "y (cm)": err[:, 1] * 100.0,
            "z (cm)": err[:, 2] * 100.0,
            "yaw (deg)": np.degrees(err[:, 3]),
        }
        return Path(plot_error_histograms(panels, path, title=title))
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    scale = (100.0, 100.0, 100.0, 180.0 / math.pi)
    units = ("cm", "cm", "cm", "deg")
    fig, axes = plt.subplots(1, 4, figsize=(14, 3))
    for i, ax in enumerate(axes):
        ax.hist(np.asarray(errors)[:, i] * scale[i], bins=60, color="tab:blue")
        ax.set_title(f"{COMPONENTS[i]} error ({units[i]})")
        ax.set_yscale("log")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


class _Drift:
    """The integrated estimates of one episode (the odometer's and dead reckoning's) and their
    position and heading errors against the true motion, taken from every step."""

    def __init__(self, odo: Any, dr: DeadReckoningOdometer, curves: dict[str, np.ndarray],
                 final: dict[str, np.ndarray], e: int) -> None:
        self.odo, self.dr, self.curves, self.final, self.e = odo, dr, curves, final, e

    def start(self, obs: Any, info: dict[str, Any]) -> None:
        if callable(getattr(self.odo, "reset", None)):
            self.odo.reset()
        self.start_pose = np.asarray(info["pose"], dtype=np.float64)
        self.seen = odometer_view(obs, info)
        self.est = {"ego": (0.0, 0.0, 0.0), "dead_reckoning": (0.0, 0.0, 0.0)}
        self.collisions = 0

    def step(self, step: Step) -> None:
        a, info, est = step.action, step.info, self.est
        seen = odometer_view(step.next_obs, info)
        est["ego"] = compose(est["ego"], self.odo.predict(self.seen, seen, a, info=info))
        self.seen = seen
        est["dead_reckoning"] = compose(est["dead_reckoning"], self.dr.motion(a))
        self.collisions += bool(info.get("collided", False))
        true_rel = egomotion(self.start_pose, info["pose"])
        for k, p in est.items():
            pos_err = math.hypot(p[0] - true_rel[0], p[1] - true_rel[1])
            self.curves[k][self.e, step.t + 1] = pos_err
            self.final[k][self.e] = (pos_err, abs(wrap_angle(p[2] - true_rel[3])))


def _drift_runner(agent: Any, env: Any, exploration: float, seed: int, device: str) -> Any:
    """The runner of :func:`odometry_drift`'s agent."""
    from sb3_egonav.agents import CollisionWalker, ShortestPathExpert

    if exploration and agent != "expert":
        raise ValueError(f"exploration is the expert's; agent {agent!r} was given with exploration {exploration}")
    if agent == "expert":
        return make_runner(ShortestPathExpert(env, exploration=exploration, seed=seed), env)
    if agent == "walk":
        return make_runner(CollisionWalker(seed=seed), env)
    return make_runner(agent, env, deterministic=False, device=device)


def odometry_drift(
    odometer: Any,
    preset: str = "habitat2019",
    split: str = "val",
    n_episodes: int = 20,
    steps: int = 100,
    seed: int = 0,
    exploration: float = 0.0,
    device: str = "cpu",
    agent: Any = "expert",
    **env_overrides: Any,
) -> dict[str, Any]:
    """Integrated localization error along an agent's episodes, against dead reckoning.

    Each episode is unrolled by ``agent`` (at most ``steps`` steps; it ends where the agent
    calls STOP, which is not stepped) in the rollout engine's episode loop; the odometer's and
    dead reckoning's estimates are integrated from the start pose along the same trajectory.
    The episodes are one sequential stream (the first is reset with ``seed``, the next ones
    continue the env's random stream, and the agent's random stream runs on), so they are
    played in order in this process.

    Args:
        odometer: An odometer object, checkpoint path, ``"oracle"`` or ``"dead_reckoning"``.
        preset: Env preset.
        split: Env split (``val`` for unseen houses).
        n_episodes: Episodes (``episode_index`` 0 .. n-1 of the split, in order).
        steps: Maximum steps per episode.
        seed: Env seed (actuation noise, exploration).
        exploration: Random-action probability of the expert (``agent="expert"`` only).
        device: Device for a checkpoint path (the odometer's and a policy's).
        agent: Whose paths: ``"expert"`` (the shortest-path expert, never STOP before the
            goal), ``"walk"`` (:class:`~sb3_egonav.agents.CollisionWalker`, a blind walk that
            collides often) or any agent form of :func:`~sb3_egonav.evaluation.evaluate`
            (``"pretrained:<policy>"``, a ``.zip``, ``"classic"``; a policy acts on the env's
            GT point goal, sampling its actions as evaluation does).
        **env_overrides: Env configuration overrides. An odometer checkpoint that reads
            another resolution than the preset's camera gets a camera of its own, as in
            :func:`~sb3_egonav.make_env`, unless ``odometer_width`` / ``odometer_height`` are given.

    Returns:
        ``{"ego": {...}, "dead_reckoning": {...}, "ratio_position": dr / ego, "episodes": n,
        "mean_steps": ..., "collision_rate": ..., "agent": ...}``, each estimate with the final
        position error (m) and heading error (rad) averaged over episodes (``position_error``,
        ``heading_error``) and the mean error at every step (``position_curve``);
        ``collision_rate`` is the share of the steps that collided.
    """
    if n_episodes < 1 or steps < 1:
        raise ValueError("n_episodes and steps must be >= 1")
    env = make_env(preset, split, seed=seed, **with_odometer_camera(preset, "ego", odometer, env_overrides))
    try:
        odo = resolve_odometer(odometer, env, device=device)
        if hasattr(odo, "check_compatible"):
            odo.check_compatible(odometer_contract(env))
        dr = DeadReckoningOdometer(*nominal_motion(env))
        expert = _drift_runner(agent, env, exploration, seed, device)
        n_eps = min(n_episodes, len(env.unwrapped.episodes))
        curves = {"ego": np.zeros((n_eps, steps + 1)), "dead_reckoning": np.zeros((n_eps, steps + 1))}
        final = {k: np.zeros((n_eps, 2)) for k in curves}
        lengths, collisions = [], []
        for e in range(n_eps):
            drift = _Drift(odo, dr, curves, final, e)
            end = play_episode(
                env, expert, seed=seed + e if e == 0 else None, options={"episode_index": e},
                agent_seed=None if agent in ("expert", "walk") else seed + e,  # a policy's sampling
                max_steps=steps, on_reset=drift.start, on_step=drift.step, stop_action=STOP,
            )
            t = end.steps  # the expert would STOP: the trajectory ends there, not stepped
            for k in curves:  # hold the last error after an early end
                curves[k][e, t + 1 :] = curves[k][e, t]
            lengths.append(t)
            collisions.append(drift.collisions)
    finally:
        env.close()
    out: dict[str, Any] = {"episodes": n_eps, "mean_steps": float(np.mean(lengths)), "steps": steps,
                           "collision_rate": sum(collisions) / max(sum(lengths), 1),
                           "agent": agent if isinstance(agent, str) else type(agent).__name__}
    for k in curves:
        out[k] = {
            "position_error": float(final[k][:, 0].mean()),
            "heading_error": float(final[k][:, 1].mean()),
            "position_error_median": float(np.median(final[k][:, 0])),
            "position_curve": curves[k].mean(0).tolist(),
        }
    ego_err = out["ego"]["position_error"]
    out["ratio_position"] = (
        out["dead_reckoning"]["position_error"] / ego_err if ego_err > 0 else float("inf")
    )
    return out

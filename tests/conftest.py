"""Shared fixtures of the test suite.

Generated files (episode splits) go to a cache folder under the repository's ``.pytest_cache``
instead of the user's home, unless ``SB3_EGONAV_CACHE`` is already set. Parallel workers may
generate the same file at the same time: writes are atomic (temp file + rename), so that is safe.
"""

from __future__ import annotations

import math
import os
import signal
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

_REPO = Path(__file__).resolve().parent.parent
os.environ.setdefault("SB3_EGONAV_CACHE", str(_REPO / ".pytest_cache" / "sb3_egonav_cache"))

from sb3_egonav.scenes.spec import Box, SceneSpec  # noqa: E402


def point_box_distance(px: float, py: float, box: Box) -> float:
    """Exact distance from a point to the (filled) oriented footprint rectangle of a box."""
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    dx, dy = px - box.center[0], py - box.center[1]
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    ex = max(abs(lx) - box.half_extents[0], 0.0)
    ey = max(abs(ly) - box.half_extents[1], 0.0)
    return math.hypot(ex, ey)


def in_floor(px: float, py: float, regions: Sequence[tuple[float, float, float, float]]) -> bool:
    """Whether a point lies in the union of axis-aligned floor rectangles."""
    return any(x0 <= px <= x1 and y0 <= py <= y1 for x0, y0, x1, y1 in regions)


def disk_in_floor(
    px: float, py: float, r: float, regions: Sequence[tuple[float, float, float, float]], n: int = 720
) -> bool:
    """Whether the disk of radius ``r`` lies in the union of floor rectangles.

    Checks the centre and ``n`` points of the circle (the sag of a chord at ``n = 720`` and
    ``r = 0.2`` m is 2e-6 m, far below the grid's resolution).
    """
    if not in_floor(px, py, regions):
        return False
    ang = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    xs, ys = px + r * np.cos(ang), py + r * np.sin(ang)
    reg = np.asarray(regions, dtype=np.float64)
    inside = (
        (xs[:, None] >= reg[:, 0]) & (xs[:, None] <= reg[:, 2])
        & (ys[:, None] >= reg[:, 1]) & (ys[:, None] <= reg[:, 3])
    ).any(axis=1)
    return bool(inside.all())


@pytest.fixture
def geom_helpers() -> dict[str, Callable]:
    """Exact geometric helpers: ``point_box_distance``, ``in_floor``, ``disk_in_floor``."""
    return {
        "point_box_distance": point_box_distance,
        "in_floor": in_floor,
        "disk_in_floor": disk_in_floor,
    }


def make_room(
    size: tuple[float, float] = (10.0, 10.0),
    boxes: Sequence[Box] = (),
    scene_id: str = "test_room",
    pad: float = 0.5,
) -> SceneSpec:
    """A rectangular room ``[0, sx] x [0, sy]`` (bounds padded so the outside is on the grid)."""
    sx, sy = size
    return SceneSpec(
        scene_id=scene_id,
        bounds=(-pad, -pad, sx + pad, sy + pad),
        boxes=tuple(boxes),
        floor_regions=((0.0, 0.0, sx, sy),),
    )


@pytest.fixture
def room_factory() -> Callable[..., SceneSpec]:
    """Factory of rectangular :class:`SceneSpec` rooms (see :func:`make_room`)."""
    return make_room


@pytest.fixture
def l_corridor() -> SceneSpec:
    """An L-shaped corridor, 1 m wide: ``[0, 6] x [0, 1]`` joined to ``[5, 6] x [0, 6]``.

    Its only reflex (inner) corner is at ``(5, 1)``.
    """
    return SceneSpec(
        scene_id="test_l_corridor",
        bounds=(-0.5, -0.5, 6.5, 6.5),
        floor_regions=((0.0, 0.0, 6.0, 1.0), (5.0, 0.0, 6.0, 6.0)),
    )


@pytest.fixture
def two_rooms() -> SceneSpec:
    """Two disconnected 3 m rooms, ``[0, 3]^2`` (with a 1x1 m pillar inside) and ``[4, 7] x [0, 3]``."""
    pillar = Box(center=(1.5, 1.5, 0.5), half_extents=(0.5, 0.5, 0.5), kind="obstacle")
    return SceneSpec(
        scene_id="test_two_rooms",
        bounds=(-0.5, -0.5, 7.5, 3.5),
        boxes=(pillar,),
        floor_regions=((0.0, 0.0, 3.0, 3.0), (4.0, 0.0, 7.0, 3.0)),
    )


@pytest.fixture(scope="session")
def tiny_env_factory():
    """Factory of small ``tiny``-split PointNav envs (``make_env`` keywords pass through).

    Every env made is closed at the end of the session.
    """
    import sb3_egonav

    made = []

    def factory(preset: str = "habitat2019", **kwargs):
        kwargs.setdefault("width", 16)
        kwargs.setdefault("height", 16)
        env = sb3_egonav.make_env(preset, "tiny", **kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance (servers on 127.0.0.1 only) for one test module, shut down after it;
    the module is skipped where the optional ray extra is not installed."""
    from sb3_egonav.envs.ray_vec_env import connect, ray_available

    if not ray_available():
        pytest.skip('the Ray backend is an optional extra: pip install -e ".[ray]"')
    ray = connect(num_cpus=2)
    yield ray
    ray.shutdown()



@pytest.fixture(autouse=True)
def _sigint_handled(request):
    """Every test starts with Python's Ctrl-C handler: a test process whose SIGINT was left
    ignored would make the Ctrl-C tests' interrupts (and their children's, which inherit an
    ignored SIGINT) vanish. A test that leaves it ignored is named in a warning."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        warnings.warn(f"{request.node.nodeid} left SIGINT ignored", RuntimeWarning, stacklevel=1)
        signal.signal(signal.SIGINT, signal.default_int_handler)

"""Navigation-grid build times of meshes: a scan-sized apartment and pybullet's samurai.urdf.

The apartment is written by this script as a scan would come: a ~100 m² flat of five rooms
(floor, ceiling, both sides of every wall, furniture), every surface triangulated densely (about
``--triangles`` triangles) with Gaussian noise along its normal and the faces in random order,
saved to a temporary ``.obj`` (or ``.glb``). For each mesh: reading it, the first grid build
(rasterization, the navigation grid, the cache file written) and the build from the cache (a new
process's first call: the grid read back from disk), for the agent of ``habitat2019``
(radius 0.1 m, height 1.5 m).

    python benchmarks/mesh_grid.py                      # apartment at 0.05 m, samurai at 0.1 and 0.05 m
    python benchmarks/mesh_grid.py --triangles 500000 --format glb --no-samurai
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from sb3_egonav.scenes import load_mesh, scene_from_mesh  # noqa: E402
from sb3_egonav.tasks import navcache  # noqa: E402

AGENT = (0.1, 1.5)
#: The apartment: 12.5 m x 8 m, walls 2.6 m high and 0.1 m thick.
W, D, H, T = 12.5, 8.0, 2.6, 0.1
# interior walls: (x0, y0, x1, y1) footprints, doors left as gaps
WALLS = [
    (5.0 - T / 2, 0.0, 5.0 + T / 2, 3.0), (5.0 - T / 2, 4.0, 5.0 + T / 2, D),       # living | rooms
    (9.0 - T / 2, 0.0, 9.0 + T / 2, 2.0), (9.0 - T / 2, 3.0, 9.0 + T / 2, D),       # kitchen | bath
    (5.0, 5.0 - T / 2, 7.0, 5.0 + T / 2), (8.0, 5.0 - T / 2, 9.0, 5.0 + T / 2),     # bedroom | study
    (9.0, 5.0 - T / 2, 10.5, 5.0 + T / 2), (11.5, 5.0 - T / 2, W, 5.0 + T / 2),
]
# furniture boxes: (x0, y0, x1, y1, height)
FURNITURE = [
    (0.5, 0.3, 2.7, 1.2, 0.8), (1.5, 3.0, 2.7, 4.2, 0.75), (5.4, 5.4, 7.4, 7.6, 0.5),
    (7.6, 7.2, 8.9, 7.9, 1.9), (9.3, 0.2, 12.3, 0.8, 0.9), (10.0, 6.0, 11.2, 7.2, 0.45),
    (3.8, 6.8, 4.9, 7.9, 2.0), (6.0, 0.3, 6.8, 1.1, 0.4),
]


def _quads() -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Every visible rectangle of the apartment: ``(corner, edge u, edge v)``, u x v its normal."""
    q = []

    def box(x0, y0, x1, y1, z0, z1, top=True):
        q.extend([
            (np.array([x0, y0, z0]), np.array([x1 - x0, 0, 0]), np.array([0, 0, z1 - z0])),   # -y face
            (np.array([x1, y1, z0]), np.array([x0 - x1, 0, 0]), np.array([0, 0, z1 - z0])),   # +y face
            (np.array([x0, y1, z0]), np.array([0, y0 - y1, 0]), np.array([0, 0, z1 - z0])),   # -x face
            (np.array([x1, y0, z0]), np.array([0, y1 - y0, 0]), np.array([0, 0, z1 - z0])),   # +x face
        ])
        if top:
            q.append((np.array([x0, y0, z1]), np.array([x1 - x0, 0, 0]), np.array([0, y1 - y0, 0])))

    q.append((np.zeros(3), np.array([W, 0, 0]), np.array([0, D, 0])))                     # floor, up
    q.append((np.array([0, 0, H]), np.array([0, D, 0]), np.array([W, 0, 0])))             # ceiling, down
    # outer walls, seen from inside
    q.append((np.array([0, 0, 0]), np.array([0, 0, H]), np.array([W, 0, 0])[[0, 1, 2]]))
    q.append((np.array([0, D, 0]), np.array([W, 0, 0]), np.array([0, 0, H])))
    q.append((np.array([0, 0, 0]), np.array([0, D, 0]), np.array([0, 0, H])))
    q.append((np.array([W, 0, 0]), np.array([0, 0, H]), np.array([0, D, 0])))
    for x0, y0, x1, y1 in WALLS:
        box(x0, y0, x1, y1, 0.0, H, top=False)
    for x0, y0, x1, y1, h in FURNITURE:
        box(x0, y0, x1, y1, 0.0, h)
    return q


def scan_mesh(n_triangles: int, noise: float = 0.004, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices, faces)`` of the apartment, about ``n_triangles`` triangles."""
    rng = np.random.default_rng(seed)
    quads = _quads()
    area = sum(float(np.linalg.norm(np.cross(u, v))) for _, u, v in quads)
    step = np.sqrt(2.0 * area / n_triangles)
    verts, faces, base = [], [], 0
    for c, u, v in quads:
        nu = max(1, int(round(np.linalg.norm(u) / step)))
        nv = max(1, int(round(np.linalg.norm(v) / step)))
        a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
        p = c + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
        n = np.cross(u, v)
        p = p + rng.normal(0.0, noise, (len(p), 1)) * (n / np.linalg.norm(n))
        i = np.arange(nu)[:, None] * (nv + 1) + np.arange(nv)[None, :]
        i = i.reshape(-1) + base
        faces.append(np.concatenate([np.stack([i, i + nv + 1, i + nv + 2], 1), np.stack([i, i + nv + 2, i + 1], 1)]))
        verts.append(p)
        base += len(p)
    f = np.concatenate(faces)
    return np.concatenate(verts), f[rng.permutation(len(f))]


def write_mesh(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    if path.suffix == ".obj":
        with open(path, "w") as fh:
            np.savetxt(fh, v, fmt="v %.5f %.5f %.5f")
            np.savetxt(fh, f + 1, fmt="f %d %d %d")
    else:  # glb, Y-up as glTF is
        import trimesh

        trimesh.Trimesh(np.stack([v[:, 0], v[:, 2], -v[:, 1]], 1), f, process=False).export(str(path))


def _fresh() -> None:
    navcache._cached_grid.cache_clear()


def time_grid(path: Path, resolution: float, label: str) -> dict[str, float]:
    """Read, first build and build from the cache of one mesh's ground-floor grid."""
    t0 = time.perf_counter()
    spec = scene_from_mesh(path, scene_id=path.name)
    t_read = time.perf_counter() - t0
    cache = navcache.grid_cache_path(spec, *AGENT, resolution)
    cache.unlink(missing_ok=True)
    _fresh()
    t0 = time.perf_counter()
    grid = navcache.navgrid_of(spec, *AGENT, resolution, progress=False)
    t_first = time.perf_counter() - t0
    _fresh()
    t0 = time.perf_counter()
    again = navcache.navgrid_of(spec, *AGENT, resolution, progress=False)
    t_cache = time.perf_counter() - t0
    assert np.array_equal(grid.free, again.free), "the cached grid differs from the built one"
    mesh = load_mesh(path, spec.mesh_scale, spec.mesh_z_up)
    print(f"{label:<28} {resolution:>5.2f} m  {len(mesh.faces):>8,} tri  {grid.shape[1]:>5} x {grid.shape[0]:<5}"
          f"  read {t_read:6.2f} s  first build {t_first:6.2f} s  from cache {t_cache:5.2f} s"
          f"  (navigable {grid.navigable_area:.1f} m²)", flush=True)
    return {"read": t_read, "first": t_first, "cache": t_cache}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--triangles", type=int, default=400_000, help="triangles of the apartment (default 400k)")
    ap.add_argument("--format", choices=("obj", "glb"), default="obj")
    ap.add_argument("--resolution", type=float, default=0.05, help="the apartment's grid resolution")
    ap.add_argument("--no-samurai", action="store_true", help="skip pybullet's samurai.urdf")
    ap.add_argument("--target", type=float, default=5.0, help="the apartment's first build should take at most this")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mesh_grid_") as tmp:
        os.environ["SB3_EGONAV_CACHE"] = os.path.join(tmp, "cache")
        path = Path(tmp) / f"apartment.{args.format}"
        t0 = time.perf_counter()
        v, f = scan_mesh(args.triangles)
        write_mesh(path, v, f)
        print(f"apartment: {W * D:.0f} m², {len(f):,} triangles, written in {time.perf_counter() - t0:.1f} s "
              f"({path.stat().st_size / 1e6:.0f} MB {args.format})", flush=True)
        res = time_grid(path, args.resolution, "apartment (scan-like)")
        verdict = "within" if res["first"] <= args.target else "OVER"
        print(f"  first build {res['first']:.2f} s: {verdict} the {args.target:g} s target", flush=True)
        if not args.no_samurai:
            import pybullet_data

            samurai = Path(pybullet_data.getDataPath()) / "samurai.urdf"
            for r in (0.1, 0.05):
                time_grid(samurai, r, "samurai.urdf")
    return 0


if __name__ == "__main__":
    sys.exit(main())

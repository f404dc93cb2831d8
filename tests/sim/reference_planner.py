"""An independent shortest-path reference for a disc among a box scene's obstacles (shapely).

Free space = the floor regions minus every blocking box footprint buffered by the radius
(shapely's round buffer: an inscribed polygon of ``quad_segs`` edges per quarter circle, so the
obstacles are a hair *smaller* than the true rounded boxes and the reference length a hair
*shorter* than the exact one: by at most ``r * (d - 2 sin(d/2))`` per ``d`` radians turned).
Shortest paths run on the visibility graph of the free polygon's vertices, every edge checked
with shapely's ``covers``. Nothing here uses the package's geometry code.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra


class ReferencePlanner:
    """Exact-reference geodesics in one scene for a disc of radius ``radius``."""

    def __init__(self, spec, radius: float, agent_height: float = 1.5, max_step: float = 0.1,
                 quad_segs: int = 4) -> None:
        floor = shapely.union_all([shapely.box(*r) for r in spec.floor_regions])
        blocks = [
            shapely.Polygon(b.footprint()).buffer(radius, quad_segs=quad_segs)
            for b in spec.boxes
            if b.z_max > max_step and b.z_min < agent_height
        ]
        # the floor's edge is an obstacle too: erode the floor by the radius
        inner = floor.buffer(-radius, quad_segs=quad_segs, join_style="mitre")
        # grown by 1 nm: a point in exact contact (a float's width inside) counts as free
        self.free = shapely.difference(inner, shapely.union_all(blocks)).buffer(1e-9, quad_segs=1)
        shapely.prepare(self.free)
        self.radius = radius
        rings = []
        polys = getattr(self.free, "geoms", [self.free])
        for p in polys:
            rings.append(np.asarray(p.exterior.coords)[:-1])
            rings.extend(np.asarray(i.coords)[:-1] for i in p.interiors)
        self.vertices = np.concatenate(rings)
        n = len(self.vertices)
        i, j = np.triu_indices(n, k=1)
        ok = self._clear(self.vertices[i], self.vertices[j])
        i, j = i[ok], j[ok]
        w = np.linalg.norm(self.vertices[i] - self.vertices[j], axis=1)
        self.edges = (np.concatenate([i, j]), np.concatenate([j, i]), np.concatenate([w, w]))

    def _clear(self, a: np.ndarray, b: np.ndarray, chunk: int = 50_000) -> np.ndarray:
        out = np.zeros(len(a), dtype=bool)
        for k in range(0, len(a), chunk):
            coords = np.stack([a[k : k + chunk], b[k : k + chunk]], axis=1)
            out[k : k + chunk] = shapely.covers(self.free, shapely.linestrings(coords))
        return out

    def navigable(self, p) -> bool:
        """Whether the disc centred at ``p`` is in free space."""
        return bool(shapely.covers(self.free, shapely.points(p[0], p[1])))

    def distance(self, start, goal) -> float:
        """Shortest-path length from ``start`` to ``goal`` (``inf`` when not connected)."""
        s, g = np.asarray(start[:2], float), np.asarray(goal[:2], float)
        if self._clear(s[None], g[None])[0]:
            return float(np.linalg.norm(s - g))
        n = len(self.vertices)
        rows, cols, w = [self.edges[0]], [self.edges[1]], [self.edges[2]]
        for idx, p in ((n, s), (n + 1, g)):
            vis = np.nonzero(self._clear(np.broadcast_to(p, (n, 2)), self.vertices))[0]
            d = np.linalg.norm(self.vertices[vis] - p, axis=1)
            rows += [vis, np.full(vis.size, idx)]
            cols += [np.full(vis.size, idx), vis]
            w += [d, d]
        graph = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(n + 2, n + 2))
        return float(dijkstra(graph.tocsr(), directed=False, indices=n)[n + 1])

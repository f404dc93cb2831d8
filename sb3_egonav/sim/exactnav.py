"""Exact navigation geometry of box worlds: clearance, swept motion and shortest paths of a disc.

The procedural houses are unions of oriented boxes on a floor made of rectangles, so the free
space of a disc agent of radius ``r`` is known in closed form: the points whose distance to every
blocking rectangle (a box footprint between the floor step and the agent's height, or a piece
of the floor's complement) is at least ``r``. This module answers every geometric question on
that exact free space:

* clearance and navigability of a point (exact point-rectangle distances);
* the time of impact of a disc moving along a line (ray against rounded rectangles), so motion
  stops at contact, to within a micrometre;
* geodesic distance: the shortest path of the disc bends only around rectangle corners, on arcs
  of radius ``r``. Each arc is replaced by the circumscribed polygon of ``arc_segments`` edges
  per quarter turn (the path stays feasible: never closer than ``r``), and shortest paths are
  found on the visibility graph of those polygon vertices (edges tested exactly against the
  rounded rectangles, pruned to segments tangent at both ends). The only approximation is the
  polygon around each arc: it lengthens a path by ``r * (2 tan(d/2) - d)`` per ``d`` radians
  turned (``d = pi / (2 * arc_segments)``), under 4 mm for a quarter turn at ``r = 0.1`` m with
  the default 3 segments.

A query point's distance is ``min |p - v| + D(v)`` over the graph vertices ``v`` visible from
``p`` (and tangent there), found exactly by testing the candidates in increasing order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from sb3_egonav.scenes.spec import SceneSpec
from sb3_egonav.sim.navgrid import NavGrid, NoPathError, rasterize_scene

__all__ = ["RectObstacles", "VisibilityGraph", "ExactGeodesicField", "ExactNavGrid", "scene_navigation", "NAV_TOLERANCE"]

#: Points within this distance (m) below the agent radius still count as navigable: the motion
#: model places the agent at contact, and floating point may leave it a hair inside.
NAV_TOLERANCE = 1e-6
_VIS_TOL = 1e-7  # a visibility segment may pass this much closer than r
_NODE_MARGIN = 1e-5  # graph vertices sit this far outside the circumscribed arc polygon
_CHUNK = 250_000  # (segments x rectangles) entries per vectorized block


def _norm(x, y):
    """Euclidean norm, elementwise, by correctly rounded operations only: the same bits
    whatever SIMD path numpy takes (hypot and the trigonometric loops may differ in the last
    bit between vector and scalar code, which would make seeded runs differ between
    processes)."""
    return np.sqrt(x * x + y * y)


def _cos(a) -> np.ndarray:
    return np.array([math.cos(v) for v in np.ravel(a)]).reshape(np.shape(a))


def _sin(a) -> np.ndarray:
    return np.array([math.sin(v) for v in np.ravel(a)]).reshape(np.shape(a))


def _floor_complement(spec: SceneSpec, margin: float = 1.0) -> list[tuple[float, float, float, float]]:
    """Axis-aligned rectangles covering the bounds (grown by ``margin``) outside the floor regions."""
    xmin, ymin, xmax, ymax = spec.bounds
    xmin, ymin, xmax, ymax = xmin - margin, ymin - margin, xmax + margin, ymax + margin
    regions = [tuple(map(float, r)) for r in spec.floor_regions]
    xs = sorted({xmin, xmax, *(v for r in regions for v in (r[0], r[2]) if xmin < v < xmax)})
    ys = sorted({ymin, ymax, *(v for r in regions for v in (r[1], r[3]) if ymin < v < ymax)})
    out = []
    for x0, x1 in zip(xs[:-1], xs[1:]):
        for y0, y1 in zip(ys[:-1], ys[1:]):
            cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            if not any(r[0] <= cx <= r[2] and r[1] <= cy <= r[3] for r in regions):
                out.append((x0, y0, x1, y1))
    # a frame around everything: nothing leaves the bounds
    t = 1.0
    out += [
        (xmin - t, ymin - t, xmax + t, ymin),
        (xmin - t, ymax, xmax + t, ymax + t),
        (xmin - t, ymin, xmin, ymax),
        (xmax, ymin, xmax + t, ymax),
    ]
    return out


class RectObstacles:
    """A set of oriented rectangles (the blocking footprints), with exact distance queries.

    Args:
        cx, cy: centres; yaw: rotation (rad, counter-clockwise); hx, hy: half sizes (m).
    """

    def __init__(self, cx, cy, yaw, hx, hy) -> None:
        self.cx = np.asarray(cx, dtype=np.float64).ravel()
        self.cy = np.asarray(cy, dtype=np.float64).ravel()
        yaw = np.asarray(yaw, dtype=np.float64).ravel()
        self.yaw = yaw
        self.cos = _cos(yaw)
        self.sin = _sin(yaw)
        self.hx = np.asarray(hx, dtype=np.float64).ravel()
        self.hy = np.asarray(hy, dtype=np.float64).ravel()
        if not (len(self.cx) == len(self.cy) == len(yaw) == len(self.hx) == len(self.hy)):
            raise ValueError("RectObstacles: all arrays need the same length")
        if (self.hx < 0).any() or (self.hy < 0).any():
            raise ValueError("RectObstacles: half sizes must be >= 0")
        self.reach = _norm(self.hx, self.hy)  # bounding-circle radius

    def __len__(self) -> int:
        return len(self.cx)

    @classmethod
    def from_scene(cls, spec: SceneSpec, agent_height: float, max_step: float = 0.1) -> RectObstacles:
        """The blocking rectangles of a box scene: box footprints that reach into the agent's
        height band ``(max_step, agent_height)``, the floor's complement and a frame around it."""
        cx, cy, yaw, hx, hy = [], [], [], [], []
        for box in spec.boxes:
            if box.z_max <= max_step or box.z_min >= agent_height:
                continue
            cx.append(box.center[0])
            cy.append(box.center[1])
            yaw.append(box.yaw)
            hx.append(box.half_extents[0])
            hy.append(box.half_extents[1])
        for x0, y0, x1, y1 in _floor_complement(spec):
            cx.append(0.5 * (x0 + x1))
            cy.append(0.5 * (y0 + y1))
            yaw.append(0.0)
            hx.append(0.5 * (x1 - x0))
            hy.append(0.5 * (y1 - y0))
        return cls(cx, cy, yaw, hx, hy)

    # ------------------------------------------------------------------ points
    def _local(self, x, y, idx=slice(None)):
        dx = x - self.cx[idx]
        dy = y - self.cy[idx]
        c, s = self.cos[idx], self.sin[idx]
        return c * dx + s * dy, -s * dx + c * dy

    def distances(self, x, y, idx=slice(None)) -> np.ndarray:
        """Distance from point(s) to each rectangle (0 inside); ``x``, ``y`` broadcast against
        the rectangles (pass ``x[:, None]`` for many points)."""
        qx, qy = self._local(x, y, idx)
        ex = np.maximum(np.abs(qx) - self.hx[idx], 0.0)
        ey = np.maximum(np.abs(qy) - self.hy[idx], 0.0)
        return _norm(ex, ey)

    def clearance(self, x: float, y: float) -> float:
        """Distance from a point to the nearest rectangle."""
        if len(self) == 0:
            return math.inf
        return float(self.distances(x, y).min())

    def clearance_many(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Clearance of many points (flat arrays), in chunks."""
        x = np.asarray(x, dtype=np.float64).ravel()
        y = np.asarray(y, dtype=np.float64).ravel()
        out = np.empty(len(x))
        step = max(1, _CHUNK // max(len(self), 1))
        for i in range(0, len(x), step):
            out[i : i + step] = self.distances(x[i : i + step, None], y[i : i + step, None]).min(axis=1)
        return out

    def away(self, x: float, y: float) -> tuple[float, float, float]:
        """``(distance, nx, ny)``: the clearance and the unit direction from the nearest
        rectangle's nearest point to the point (zero inside a rectangle)."""
        d = self.distances(x, y)
        m = int(np.argmin(d))
        if d[m] <= 0.0:
            return 0.0, 0.0, 0.0
        qx, qy = self._local(x, y, m)
        vx = qx - min(max(qx, -self.hx[m]), self.hx[m])
        vy = qy - min(max(qy, -self.hy[m]), self.hy[m])
        c, s = self.cos[m], self.sin[m]
        wx, wy = c * vx - s * vy, s * vx + c * vy
        n = math.hypot(wx, wy)
        return float(d[m]), wx / n, wy / n

    # ------------------------------------------------------------------ motion
    def time_of_impact(self, x: float, y: float, ux: float, uy: float, length: float, r: float) -> float:
        """How far (m, at most ``length``) a disc of radius ``r`` at ``(x, y)`` moves along the
        unit direction ``(ux, uy)`` before it touches a rectangle.

        A rectangle the disc already touches blocks only a move that brings it closer.
        """
        sel = np.nonzero(_norm(self.cx - x, self.cy - y) <= self.reach + r + length + 1e-9)[0]
        if sel.size == 0:
            return length
        qx, qy = self._local(x, y, sel)
        hx, hy = self.hx[sel], self.hy[sel]
        ex = np.maximum(np.abs(qx) - hx, 0.0)
        ey = np.maximum(np.abs(qy) - hy, 0.0)
        d0 = _norm(ex, ey)
        if d0.min() >= r + length + 1e-9:  # nothing within reach of the move: no contact
            return length
        c, s = self.cos[sel], self.sin[sel]
        lx, ly = c * ux + s * uy, -s * ux + c * uy
        touching = d0 < r + 1e-9
        if touching.any():
            # derivative of the distance along the move: (grad . u)
            with np.errstate(invalid="ignore", divide="ignore"):
                rate = (np.sign(qx) * ex * lx + np.sign(qy) * ey * ly) / d0
            if np.any(touching & ((rate < -1e-9) | (d0 <= 0.0))):
                return 0.0
        keep = ~touching
        qx, qy, lx, ly, hx, hy = qx[keep], qy[keep], lx[keep], ly[keep], hx[keep], hy[keep]
        # the rounded rectangle = two boxes (grown along x, along y) and four corner discs,
        # all tested at once: entry into the boxes by slabs, into the discs by the quadratic
        bx, by = np.concatenate([hx + r, hx]), np.concatenate([hy, hy + r])
        ox, oy = np.concatenate([qx, qx]), np.concatenate([qy, qy])
        dx, dy = np.concatenate([lx, lx]), np.concatenate([ly, ly])
        ix = 1.0 / np.where(np.abs(dx) < 1e-12, 1e-12, dx)
        iy = 1.0 / np.where(np.abs(dy) < 1e-12, 1e-12, dy)
        ax1, ax2 = (-bx - ox) * ix, (bx - ox) * ix
        ay1, ay2 = (-by - oy) * iy, (by - oy) * iy
        tnear = np.maximum(np.minimum(ax1, ax2), np.minimum(ay1, ay2))
        tfar = np.minimum(np.maximum(ax1, ax2), np.maximum(ay1, ay2))
        t_box = np.where((tnear <= tfar) & (tnear >= 0.0), tnear, np.inf)
        kx = (hx[:, None] * _CORNER_X - qx[:, None]) * -1.0  # disc centre to the origin, local
        ky = (hy[:, None] * _CORNER_Y - qy[:, None]) * -1.0
        b = kx * lx[:, None] + ky * ly[:, None]
        disc = b * b - (kx * kx + ky * ky - r * r)
        root = -b - np.sqrt(np.maximum(disc, 0.0))
        t_disc = np.where((disc >= 0.0) & (root >= 0.0), root, np.inf)
        t = min(t_box.min(initial=np.inf), t_disc.min(initial=np.inf))
        return float(min(max(t, 0.0), length))

    # ------------------------------------------------------------------ segments
    def segments_clear(self, a: np.ndarray, b: np.ndarray, r: float, tol: float = _VIS_TOL) -> np.ndarray:
        """Whether each segment ``a[i] -> b[i]`` (``(S, 2)`` arrays) keeps a distance of at least
        ``r - tol`` to every rectangle, i.e. whether the disc can sweep along it."""
        a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        out = np.ones(len(a), dtype=bool)
        if len(self) == 0 or len(a) == 0:
            return out
        step = max(1, _CHUNK // len(self))
        for i in range(0, len(a), step):
            out[i : i + step] = self._segments_clear(a[i : i + step], b[i : i + step], r - tol)
        return out

    def _segments_clear(self, a: np.ndarray, b: np.ndarray, rr: float) -> np.ndarray:
        # broad phase: only rectangles whose bounding circle comes within rr of the segment
        ax, ay = a[:, 0:1] - self.cx, a[:, 1:2] - self.cy
        dx, dy = b[:, 0:1] - a[:, 0:1], b[:, 1:2] - a[:, 1:2]
        inv = 1.0 / np.maximum(dx * dx + dy * dy, 1e-300)
        t0 = np.minimum(np.maximum(-(ax * dx + ay * dy) * inv, 0.0), 1.0)
        near = _norm(ax + t0 * dx, ay + t0 * dy) < self.reach + rr
        si, mi = np.nonzero(near)
        ok = np.ones(len(a), dtype=bool)
        if si.size == 0:
            return ok
        # narrow phase on the (segment, rectangle) pairs, in each rectangle's frame; the
        # segment misses the rounded rectangle iff it misses the rectangle and its endpoints and
        # the rectangle's corners keep rr from the other shape
        c, s = self.cos[mi, None], self.sin[mi, None]
        hx, hy = self.hx[mi, None], self.hy[mi, None]
        px, py = ax[si, mi, None], ay[si, mi, None]
        ex, ey = dx[si], dy[si]
        qx, qy = c * px + s * py, -s * px + c * py  # segment start, local
        lx, ly = c * ex + s * ey, -s * ex + c * ey  # segment direction, local
        # endpoints to the rectangle (columns 0, 1) and corners to the segment (columns 2-5)
        ends_x = np.concatenate([qx, qx + lx], axis=1)
        ends_y = np.concatenate([qy, qy + ly], axis=1)
        d_ends = _norm(np.maximum(np.abs(ends_x) - hx, 0.0), np.maximum(np.abs(ends_y) - hy, 0.0))
        kx, ky = hx * _CORNER_X, hy * _CORNER_Y
        t = np.minimum(np.maximum(((kx - qx) * lx + (ky - qy) * ly) * inv[si], 0.0), 1.0)
        d_corner = _norm(qx + t * lx - kx, qy + t * ly - ky)
        dmin = np.minimum(d_ends.min(axis=1), d_corner.min(axis=1))
        bad = (dmin < rr) | _segment_hits_box(qx[:, 0], qy[:, 0], lx[:, 0], ly[:, 0], hx[:, 0], hy[:, 0])
        ok[si[bad]] = False
        return ok


_CORNER_X = np.array([-1.0, 1.0, -1.0, 1.0])
_CORNER_Y = np.array([-1.0, -1.0, 1.0, 1.0])


def _slab(o, d, h):
    """Parameter interval where ``o + t d`` lies in ``[-h, h]`` (all reals / none when d = 0)."""
    par = np.abs(d) < 1e-15
    inv = 1.0 / np.where(par, 1.0, d)
    t1 = (-h - o) * inv
    t2 = (h - o) * inv
    inside = np.abs(o) <= h
    lo = np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    hi = np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    return lo, hi


def _segment_hits_box(ax, ay, dx, dy, hx, hy):
    """Whether segments ``a + t d`` (t in [0, 1]) meet boxes ``|x| <= hx, |y| <= hy``."""
    lo_x, hi_x = _slab(ax, dx, hx)
    lo_y, hi_y = _slab(ay, dy, hy)
    return np.maximum(np.maximum(lo_x, lo_y), 0.0) <= np.minimum(np.minimum(hi_x, hi_y), 1.0)


def _tangent(ux, uy, a, b, tol: float = 1e-4) -> np.ndarray:
    """Whether lines of direction ``u`` through vertices with edge directions ``a``, ``b`` leave
    both polygon edges on one side (a taut path may bend there). A far end within ``tol``
    radians, or within twice the vertex margin, of an edge's line counts as on it: a point in
    contact with a face lies on that edge's line, a hair inside the vertex margin (and a short
    face makes that hair a large angle). The test only prunes edges, so erring on the
    permissive side never changes a distance."""
    ca = ux * a[..., 1] - uy * a[..., 0]  # the far end's offset from each edge's line
    cb = ux * b[..., 1] - uy * b[..., 0]
    slack = tol * np.sqrt(ux * ux + uy * uy) + 2 * _NODE_MARGIN
    return (ca * cb >= 0.0) | (np.abs(ca) <= slack) | (np.abs(cb) <= slack)


class VisibilityGraph:
    """Shortest paths of a disc among rectangles, on the graph of arc-polygon vertices.

    Args:
        rects: the blocking rectangles.
        radius: the disc's radius (m).
        arc_segments: edges of the polygon that replaces each quarter-turn arc around a corner.
    """

    def __init__(self, rects: RectObstacles, radius: float, arc_segments: int = 3) -> None:
        if radius <= 0:
            raise ValueError(f"radius must be > 0, got {radius}")
        if arc_segments < 1:
            raise ValueError(f"arc_segments must be >= 1, got {arc_segments}")
        self.rects = rects
        self.radius = float(radius)
        self.arc_segments = int(arc_segments)
        self.nodes, self.edge_a, self.edge_b = self._make_nodes()
        self.graph = self._make_edges()

    def _make_nodes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rc, r, k = self.rects, self.radius, self.arc_segments
        delta = 0.5 * math.pi / k
        rho = r / math.cos(0.5 * delta) + _NODE_MARGIN
        pos, ea, eb, owner, corner = [], [], [], [], []
        for q, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
            lx, ly = sx * rc.hx, sy * rc.hy
            cx = rc.cx + rc.cos * lx - rc.sin * ly
            cy = rc.cy + rc.sin * lx + rc.cos * ly
            for j in range(k):
                base = rc.yaw + q * 0.5 * math.pi
                phi = base + (j + 0.5) * delta
                nxt, prv = base + (j + 1) * delta, base + j * delta
                pos.append(np.stack([cx + rho * _cos(phi), cy + rho * _sin(phi)], axis=1))
                ea.append(np.stack([-_sin(nxt), _cos(nxt)], axis=1))
                eb.append(np.stack([_sin(prv), -_cos(prv)], axis=1))
                owner.append(np.arange(len(rc)))
                corner.append(np.stack([cx, cy], axis=1))
        pos, ea, eb, owner, corner = (np.concatenate(v) for v in (pos, ea, eb, owner, corner))
        keep = rc.clearance_many(pos[:, 0], pos[:, 1]) >= r
        # a vertex within r of another box (a gap a hair wider than 2r, narrower than the
        # polygon's): closer to its corner, where the gap leaves room, it can still be a bend
        # point of the paths through the gap (every edge is tested exactly anyway)
        out = (corner + (pos - corner) * ((r + _NODE_MARGIN) / rho))[~keep]
        moved = np.zeros(len(out), dtype=bool)
        for f in (0.5, 0.25, 0.1, 0.0):
            todo = np.nonzero(~moved)[0]
            if not todo.size:
                break
            c = corner[~keep][todo]
            u = (pos[~keep][todo] - c) / rho
            cand = c + u * (r + _NODE_MARGIN + f * (rho - r - _NODE_MARGIN))
            ok = rc.clearance_many(cand[:, 0], cand[:, 1]) >= r
            out[todo[ok]] = cand[ok]
            moved[todo[ok]] = True
        pos = pos.copy()
        pos[np.nonzero(~keep)[0][moved]] = out[moved]
        keep[np.nonzero(~keep)[0][moved]] = True
        self.owner = owner[keep]
        return pos[keep], ea[keep], eb[keep]

    def escape(self, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """Links out of the thin slivers between a corner's true arc and its polygon.

        A point closer to a box corner than the polygon's vertices (an agent in contact with
        the corner, a start sampled beside it) sees no vertex of that corner along a straight
        line. It first steps radially out onto the polygon (at most ``r (1 / cos(d/2) - 1)``,
        3.5 mm at r = 0.1 m with 3 segments), and from there follows the polygon's edge.

        Returns:
            ``(nodes, lengths)``: vertices reachable that way and the length of the way.
        """
        rc, r, k = self.rects, self.radius, self.arc_segments
        delta = 0.5 * math.pi / k
        qx, qy = rc._local(x, y)
        ax, ay = np.abs(qx) - rc.hx, np.abs(qy) - rc.hy
        near = np.nonzero((ax > 0) & (ay > 0) & (_norm(ax, ay) < r / math.cos(0.5 * delta) + _NODE_MARGIN))[0]
        nodes, lengths = [], []
        for m in near:
            sx, sy = (1.0 if qx[m] > 0 else -1.0), (1.0 if qy[m] > 0 else -1.0)
            ex, ey = qx[m] - sx * rc.hx[m], qy[m] - sy * rc.hy[m]  # from the corner, local
            quarter = {(1.0, 1.0): 0, (-1.0, 1.0): 1, (-1.0, -1.0): 2, (1.0, -1.0): 3}[(sx, sy)]
            t = (math.atan2(ey, ex) - quarter * 0.5 * math.pi) % (2 * math.pi)
            t = min(t, 0.5 * math.pi)
            phi = min(max(round(t / delta), 0), k) * delta
            rad = r / math.cos(t - phi) + _NODE_MARGIN
            ang = math.atan2(ey, ex) + rc.yaw[m]
            cxw = rc.cx[m] + rc.cos[m] * sx * rc.hx[m] - rc.sin[m] * sy * rc.hy[m]
            cyw = rc.cy[m] + rc.sin[m] * sx * rc.hx[m] + rc.cos[m] * sy * rc.hy[m]
            px, py = cxw + rad * math.cos(ang), cyw + rad * math.sin(ang)
            if not rc.segments_clear(np.array([[x, y]]), np.array([[px, py]]), r)[0]:
                continue
            cand = np.nonzero(self.owner == m)[0]
            ok = rc.segments_clear(np.broadcast_to([px, py], (cand.size, 2)), self.nodes[cand], r)
            cand = cand[ok]
            nodes.append(cand)
            lengths.append(math.hypot(px - x, py - y) + _norm(self.nodes[cand, 0] - px, self.nodes[cand, 1] - py))
        if not nodes:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        return np.concatenate(nodes), np.concatenate(lengths)

    def _make_edges(self):
        p = self.nodes
        n = len(p)
        i, j = np.triu_indices(n, k=1)
        ux = p[j, 0] - p[i, 0]
        uy = p[j, 1] - p[i, 1]
        cand = _tangent(ux, uy, self.edge_a[i], self.edge_b[i]) & _tangent(ux, uy, self.edge_a[j], self.edge_b[j])
        i, j = i[cand], j[cand]
        ok = self.rects.segments_clear(p[i], p[j], self.radius)
        i, j = i[ok], j[ok]
        w = _norm(p[j, 0] - p[i, 0], p[j, 1] - p[i, 1])
        # n + 1 nodes: the last one is the goal of a field (its edges are added per goal)
        return coo_matrix((np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))),
                          shape=(n + 1, n + 1)).tocsr()

    def visible_nodes(self, x: float, y: float) -> np.ndarray:
        """Indices of the vertices a taut path from ``(x, y)`` can go straight to."""
        p = self.nodes
        ux, uy = x - p[:, 0], y - p[:, 1]
        cand = np.nonzero(_tangent(ux, uy, self.edge_a, self.edge_b))[0]
        pt = np.broadcast_to(np.array([x, y]), (cand.size, 2))
        return cand[self.rects.segments_clear(pt, p[cand], self.radius)]

    def field(self, goal: Sequence[float]) -> ExactGeodesicField:
        """Shortest-path distances from every vertex to ``goal`` (one Dijkstra)."""
        gx, gy = float(goal[0]), float(goal[1])
        n = len(self.nodes)
        vis = self.visible_nodes(gx, gy)
        w = _norm(self.nodes[vis, 0] - gx, self.nodes[vis, 1] - gy)
        esc, esc_w = self.escape(gx, gy)
        if esc.size:  # the goal beside a corner: the way out of its sliver too (the shorter
            # link per vertex: duplicate entries of a sparse matrix would add up)
            best = dict(zip(vis.tolist(), w.tolist()))
            for v, length in zip(esc.tolist(), esc_w.tolist()):
                best[v] = min(length, best.get(v, math.inf))
            vis = np.fromiter(best, dtype=np.int64, count=len(best))
            w = np.fromiter(best.values(), dtype=np.float64, count=len(best))
        extra = coo_matrix((np.concatenate([w, w]),
                            (np.concatenate([vis, np.full(vis.size, n)]), np.concatenate([np.full(vis.size, n), vis]))),
                           shape=(n + 1, n + 1)).tocsr()
        dist, pred = dijkstra(self.graph + extra, directed=False, indices=n, return_predecessors=True)
        return ExactGeodesicField(self, (gx, gy), dist[:n], pred[:n])


class ExactGeodesicField:
    """Exact (up to the arc polygons) geodesic distance of a disc to one goal point.

    Attributes:
        goal: the goal ``(x, y)``.
        node_distance: shortest-path length from each graph vertex to the goal (``inf``: no path).
    """

    def __init__(self, graph: VisibilityGraph, goal: tuple[float, float], node_distance: np.ndarray,
                 predecessor: np.ndarray) -> None:
        self.graph = graph
        self.goal = goal
        self.node_distance = node_distance
        self._pred = predecessor
        reach = np.isfinite(node_distance)
        self._idx = np.nonzero(reach)[0]
        self._pos = graph.nodes[self._idx]
        self._d = node_distance[self._idx]
        self._ea = graph.edge_a[self._idx]
        self._eb = graph.edge_b[self._idx]
        self._targets = np.concatenate([self._pos, [goal]])  # the goal last
        self._memo: dict[tuple[float, float], tuple[float, int]] = {}

    def _one(self, x: float, y: float) -> tuple[float, int]:
        """:meth:`query` for one point, remembered for the last few points (a step asks about
        the agent's position several times: reward, expert, path)."""
        key = (x, y)
        hit = self._memo.get(key)
        if hit is None:
            hit = self._memo[key] = self._solve_one(x, y)
            if len(self._memo) > 16:
                self._memo.pop(next(iter(self._memo)))
        return hit

    def _solve_one(self, x: float, y: float) -> tuple[float, int]:
        """The per-step query: at most two visibility calls, the goal and the 15 best candidates
        first, then all the others."""
        g = self.graph
        ux = x - self._pos[:, 0]
        uy = y - self._pos[:, 1]
        vals = np.where(_tangent(ux, uy, self._ea, self._eb), np.sqrt(ux * ux + uy * uy) + self._d, np.inf)
        # the goal's lower bound |p - g| is below every vertex's (triangle inequality): first
        vals = np.append(vals, math.hypot(x - self.goal[0], y - self.goal[1]))
        order = np.argsort(vals)
        order = order[: int(np.isfinite(vals).sum())]
        pt = np.array([[x, y]])
        best = (math.inf, -2)
        for idx in (order[:16], order[16:]):
            if not idx.size:
                break
            vis = g.rects.segments_clear(np.broadcast_to(pt, (idx.size, 2)), self._targets[idx], g.radius)
            if vis.any():
                j = int(idx[int(np.argmax(vis))])
                best = (float(vals[j]), (-1 if j == len(self._idx) else int(self._idx[j])))
                break
        return self._escape_better(x, y, best)

    def _escape_better(self, x: float, y: float, best: tuple[float, int]) -> tuple[float, int]:
        """``best``, or the way out of a corner's sliver (:meth:`VisibilityGraph.escape`) when
        that is shorter."""
        nodes, lengths = self.graph.escape(x, y)
        if nodes.size:
            tot = lengths + self.node_distance[nodes]
            i = int(np.argmin(tot))
            if tot[i] < best[0]:
                return float(tot[i]), int(nodes[i])
        return best

    # ------------------------------------------------------------------ queries
    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances of ``(Q, 2)`` points and the vertex each one's path goes to first
        (``-1``: straight to the goal; ``-2``: no path)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        q = len(pts)
        g = self.graph
        gx, gy = self.goal
        ux = pts[:, 0:1] - self._pos[None, :, 0]
        uy = pts[:, 1:2] - self._pos[None, :, 1]
        vals = _norm(ux, uy) + self._d[None, :]
        vals = np.where(_tangent(ux, uy, self._ea[None], self._eb[None]), vals, np.inf)
        # the goal as one more candidate (column -1)
        vals = np.concatenate([vals, _norm(pts[:, 0] - gx, pts[:, 1] - gy)[:, None]], axis=1)
        targets = np.concatenate([self._pos, [[gx, gy]]])
        dist = np.full(q, np.inf)
        first = np.full(q, -2, dtype=np.int64)
        todo = np.arange(q)
        k = 8
        while todo.size:
            v = vals[todo]
            kk = min(k, v.shape[1])
            part = np.argpartition(v, kk - 1, axis=1)[:, :kk] if kk < v.shape[1] else np.tile(np.arange(v.shape[1]), (len(todo), 1))
            order = np.take_along_axis(part, np.argsort(np.take_along_axis(v, part, axis=1), axis=1), axis=1)
            cv = np.take_along_axis(v, order, axis=1)
            finite = np.isfinite(cv)
            rows, cols = np.nonzero(finite)
            vis = np.zeros_like(finite)
            if rows.size:
                a = pts[todo[rows]]
                b = targets[order[rows, cols]]
                vis[rows, cols] = g.rects.segments_clear(a, b, g.radius)
            hit = vis.any(axis=1)
            pick = np.argmax(vis, axis=1)
            done = todo[hit]
            col = order[hit, pick[hit]]
            dist[done] = cv[hit, pick[hit]]
            first[done] = np.where(col == len(self._idx), -1, self._idx[np.minimum(col, len(self._idx) - 1)])
            # unresolved rows (every candidate tested so far hidden): drop those, widen the search
            rest = np.nonzero(~hit & finite.all(axis=1))[0]
            if not rest.size:
                break
            sub = vals[todo[rest]]
            np.put_along_axis(sub, order[rest], np.inf, axis=1)
            vals[todo[rest]] = sub
            todo = todo[rest]
            k *= 4
        for i in range(q):
            dist[i], first[i] = self._escape_better(float(pts[i, 0]), float(pts[i, 1]), (dist[i], int(first[i])))
        return dist, first

    def distance(self, x: float, y: float) -> float:
        """Geodesic distance from ``(x, y)`` to the goal (``inf`` when no path)."""
        return self._one(float(x), float(y))[0]

    def distances(self, points: np.ndarray) -> np.ndarray:
        """Geodesic distances of ``(Q, 2)`` points."""
        return self.query(points)[0]

    def distance_via_nearest(self, x: float, y: float) -> float:
        """:meth:`distance`, finite also where no exact path exists (a point squeezed off the
        goal's region by numerical contact): the best vertex ignoring visibility."""
        d = self.distance(x, y)
        if d < math.inf or not self._idx.size:
            return d
        return float((_norm(self._pos[:, 0] - x, self._pos[:, 1] - y) + self._d).min())

    def path(self, start_xy: Sequence[float], step: float | None = None, max_points: int = 20000) -> np.ndarray:
        """Shortest path from ``start_xy`` to the goal: ``(N, 2)`` corner points.

        Raises:
            NoPathError: the start is not connected to the goal.
        """
        x, y = float(start_xy[0]), float(start_xy[1])
        d, v = self._one(x, y)
        if not math.isfinite(d):
            raise NoPathError(f"no path from {tuple(start_xy)} to goal {self.goal}")
        pts = [(x, y)]
        n = len(self.graph.nodes)
        while v >= 0 and v < n and len(pts) < max_points:
            pts.append(tuple(self.graph.nodes[v]))
            v = int(self._pred[v])
        pts.append(self.goal)
        return np.asarray(pts, dtype=np.float64)

    def lookahead(self, x: float, y: float, distance: float) -> tuple[float, float]:
        """The point ``distance`` metres further along the shortest path from ``(x, y)`` (the
        goal when it is closer; ``(x, y)`` itself when there is no path)."""
        try:
            pts = self.path((x, y))
        except ValueError:
            return x, y
        left = float(distance)
        for (ax, ay), (bx, by) in zip(pts[:-1], pts[1:]):
            seg = math.hypot(bx - ax, by - ay)
            if seg >= left and seg > 0:
                t = left / seg
                return ax + t * (bx - ax), ay + t * (by - ay)
            left -= seg
        return self.goal



class ExactNavGrid(NavGrid):
    """A :class:`~sb3_egonav.sim.navgrid.NavGrid` whose geometry is exact: clearance, motion and
    geodesic distance come from the scene's rectangles; the raster (``free``, ``floor``,
    ``islands``) only serves sampling and drawing, its cells free when their centre is.

    Args:
        spec: a box scene (no mesh).
        agent_radius, agent_height: the disc agent.
        resolution: raster cell size (m).
        max_step: boxes no higher than this are stepped over.
        arc_segments: see :class:`VisibilityGraph`.
    """

    exact = True

    def __init__(self, spec: SceneSpec, agent_radius: float, agent_height: float, resolution: float = 0.05,
                 max_step: float = 0.1, arc_segments: int = 3) -> None:
        if spec.mesh_path is not None:
            raise ValueError(f"scene {spec.scene_id!r} has a mesh: its geometry is not a set of boxes")
        floor, obstacle, origin = rasterize_scene(spec, resolution, agent_height, max_step)
        super().__init__(floor, obstacle, origin, resolution, agent_radius)
        self.rects = RectObstacles.from_scene(spec, agent_height, max_step)
        self.free = self._free_cells()
        self._graph: VisibilityGraph | None = None
        self._arc_segments = int(arc_segments)

    def _free_cells(self) -> np.ndarray:
        """Cells whose centre is navigable: each rectangle blocks the cells within ``r`` of it,
        computed on the window of its bounding box."""
        rc, r, res = self.rects, self.agent_radius - NAV_TOLERANCE, self.resolution
        ny, nx = self.shape
        blocked = np.zeros((ny, nx), dtype=bool)
        ex = np.abs(rc.cos) * rc.hx + np.abs(rc.sin) * rc.hy + r
        ey = np.abs(rc.sin) * rc.hx + np.abs(rc.cos) * rc.hy + r
        for m in range(len(rc)):
            i0 = max(int((rc.cx[m] - ex[m] - self.origin[0]) / res) - 1, 0)
            i1 = min(int((rc.cx[m] + ex[m] - self.origin[0]) / res) + 2, nx)
            j0 = max(int((rc.cy[m] - ey[m] - self.origin[1]) / res) - 1, 0)
            j1 = min(int((rc.cy[m] + ey[m] - self.origin[1]) / res) + 2, ny)
            if i0 >= i1 or j0 >= j1:
                continue
            xs = self.origin[0] + (np.arange(i0, i1) + 0.5) * res
            ys = self.origin[1] + (np.arange(j0, j1) + 0.5) * res
            d = rc.distances(xs[None, :], ys[:, None], m)
            blocked[j0:j1, i0:i1] |= d < r
        return ~blocked

    @property
    def graph(self) -> VisibilityGraph:
        """The visibility graph (built on first use)."""
        if self._graph is None:
            self._graph = VisibilityGraph(self.rects, self.agent_radius, self._arc_segments)
        return self._graph

    def clearance_at(self, x: float, y: float) -> float:
        """Exact distance to the nearest obstacle (metres)."""
        return self.rects.clearance(x, y)

    def is_navigable(self, x: float, y: float) -> bool:
        """Whether the disc centred at ``(x, y)`` overlaps no obstacle (to ``NAV_TOLERANCE``)."""
        return self.rects.clearance(x, y) >= self.agent_radius - NAV_TOLERANCE

    def clearance_gradient(self, x: float, y: float) -> tuple[float, float]:
        """Unit direction away from the nearest obstacle."""
        _, nx_, ny_ = self.rects.away(x, y)
        return nx_, ny_

    def contact_normal(self, x: float, y: float) -> tuple[float, float]:
        """Unit direction away from the nearest obstacle (the normal of a contact there)."""
        return self.clearance_gradient(x, y)

    def sweep(self, x: float, y: float, dx: float, dy: float) -> float:
        """Fraction of the move ``(dx, dy)`` the disc makes before it touches an obstacle."""
        length = math.hypot(dx, dy)
        if length <= 0.0:
            return 1.0
        t = self.rects.time_of_impact(x, y, dx / length, dy / length, length, self.agent_radius)
        return t / length

    def geodesic_field(self, goal_xy: Sequence[float]) -> ExactGeodesicField:
        """Exact geodesic distance field to ``goal_xy``.

        Raises:
            ValueError: the goal is not navigable.
        """
        gx, gy = float(goal_xy[0]), float(goal_xy[1])
        if not self.is_navigable(gx, gy):
            raise ValueError(f"goal {(gx, gy)} is not on the navigable area")
        return self.graph.field((gx, gy))


def scene_navigation(spec: SceneSpec, agent_radius: float, agent_height: float, resolution: float = 0.05) -> NavGrid:
    """The navigation geometry of a scene: exact for box scenes, a raster grid for meshes."""
    if spec.mesh_path is None:
        grid = ExactNavGrid(spec, agent_radius, agent_height, resolution)
    else:
        grid = NavGrid.from_scene(spec, agent_radius, agent_height, resolution)
    if not grid.free.any():
        raise ValueError(f"scene {spec.scene_id!r} has no navigable cell for an agent of radius {agent_radius} m")
    return grid

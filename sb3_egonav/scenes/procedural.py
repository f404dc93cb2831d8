"""Procedural houses: rooms, corridors, doorways, walls and furniture as boxes.

A house is built in five steps, all driven by one ``numpy.random.Generator(PCG64(seed))`` so
the same seed always gives the same :class:`~sb3_egonav.scenes.spec.SceneSpec`:

1. *Footprint*: a rectangle, or an L or U shape made of two or three rectangles.
2. *Rooms*: every footprint rectangle is split into rooms (recursive binary splitting); the
   largest rectangle of bigger houses gets a corridor, a narrow strip with rooms along it.
3. *Doors*: the rooms that share enough wall are joined by a random spanning tree of doorways
   (preferring the corridor) plus a few extra ones, so the house is one connected space.
4. *Walls*: every room gets its own coloured inner wall face, one box per straight wall piece
   between doors; the outside of the house is closed by one box per straight outer segment.
5. *Furniture*: beds, sofas, tables, shelves, cabinets against the walls, free-standing
   tables and chairs, and low obstacles (boxes, footstools, low tables). A door's clear zone
   is never blocked, and every item is checked against a raster of the room so that the free
   floor stays one connected region (for an agent radius of up to ``_CHECK_RADIUS``).

The world frame is the simulator's: metres, z up, floor at z = 0. Coordinates of rooms are
wall centre lines; the walls have thickness ``t`` (0.10-0.15 m) centred on those lines.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_egonav.scenes.spec import Box, SceneSpec

__all__ = ["generate_house", "GENERATOR_VERSION", "SIZES"]

GENERATOR_VERSION = 1
SIZES = ("full", "tiny")

_MAX_LAYOUT_ATTEMPTS = 200
_ITEM_ATTEMPTS = 12
_DOOR_MIN, _DOOR_MAX = 0.8, 1.2
_DOOR_CLEAR_DEPTH = 0.7  # free depth in front of each side of a door
_DOOR_CLEAR_SIDE = 0.1  # free margin beyond each end of a door opening
_CORRIDOR_MIN, _CORRIDOR_MAX = 1.1, 1.6  # clear corridor width
_CHECK_RES = 0.05  # raster resolution of the room connectivity check
_CHECK_RADIUS = 0.26  # agent radius (plus raster slack) the connectivity check is done for
_ITEM_GAP = 0.05  # minimum gap between two items
_WALL_GAP = 0.02  # gap between a wall and an item against it
_FREE_WALL_MARGIN = 0.55  # free-standing items keep this much floor to the walls
_MAX_COVER = 0.3  # at most this share of a room's floor is covered by items
_MAX_BOXES = 118


@dataclass
class _Room:
    """A rectangular room in wall-centre coordinates."""

    x0: float
    y0: float
    x1: float
    y1: float
    kind: str = "room"  # "room" or "corridor"
    type: str = "room"
    color: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    doors: list[int] = field(default_factory=list)

    @property
    def area(self) -> float:
        return (self.x1 - self.x0) * (self.y1 - self.y0)


@dataclass
class _Door:
    """A doorway in the wall between rooms ``a`` and ``b``.

    ``axis`` is the direction the wall runs along (``"x"``: a horizontal wall at ``y = line``,
    ``"y"``: a vertical wall at ``x = line``); the opening spans ``center +- width / 2`` along it.
    """

    a: int
    b: int
    axis: str
    line: float
    center: float
    width: float


@dataclass(frozen=True)
class _ItemType:
    name: str
    place: str  # "wall" or "free"
    kind: str  # Box.kind
    w: tuple[float, float]  # size along the wall (or x for free items)
    d: tuple[float, float]  # depth away from the wall
    h: tuple[float, float]
    palette: str


def _t(name, place, kind, w, d, h, palette) -> _ItemType:
    return _ItemType(name, place, kind, w, d, h, palette)


_ITEMS = {
    it.name: it
    for it in (
        _t("bed_double", "wall", "furniture", (1.4, 1.8), (1.9, 2.1), (0.45, 0.6), "fabric"),
        _t("bed_single", "wall", "furniture", (0.9, 1.0), (1.9, 2.0), (0.45, 0.55), "fabric"),
        _t("wardrobe", "wall", "furniture", (0.9, 1.8), (0.55, 0.65), (1.9, 2.2), "wood"),
        _t("shelf", "wall", "furniture", (0.6, 1.2), (0.28, 0.4), (1.7, 2.0), "wood"),
        _t("desk", "wall", "furniture", (1.0, 1.5), (0.6, 0.8), (0.72, 0.78), "wood"),
        _t("nightstand", "wall", "furniture", (0.4, 0.5), (0.4, 0.45), (0.45, 0.6), "wood"),
        _t("sofa", "wall", "furniture", (1.6, 2.3), (0.8, 0.95), (0.75, 0.9), "fabric"),
        _t("tv_stand", "wall", "furniture", (1.0, 1.8), (0.4, 0.5), (0.45, 0.6), "wood"),
        _t("counter", "wall", "furniture", (1.2, 2.6), (0.6, 0.65), (0.88, 0.92), "appliance"),
        _t("fridge", "wall", "furniture", (0.6, 0.75), (0.65, 0.75), (1.7, 1.9), "appliance"),
        _t("cabinet", "wall", "furniture", (0.6, 1.2), (0.4, 0.6), (0.8, 1.2), "wood"),
        _t("bathtub", "wall", "furniture", (1.5, 1.7), (0.7, 0.8), (0.5, 0.6), "appliance"),
        _t("toilet", "wall", "furniture", (0.38, 0.45), (0.6, 0.7), (0.4, 0.75), "appliance"),
        _t("sink", "wall", "furniture", (0.6, 0.9), (0.45, 0.5), (0.82, 0.9), "appliance"),
        _t("armchair", "free", "obstacle", (0.75, 0.9), (0.75, 0.9), (0.8, 0.95), "fabric"),
        _t("dining_table", "free", "obstacle", (1.2, 1.8), (0.8, 1.0), (0.73, 0.77), "wood"),
        _t("side_table", "free", "obstacle", (0.5, 0.7), (0.5, 0.7), (0.55, 0.75), "wood"),
        _t("plant", "free", "obstacle", (0.35, 0.5), (0.35, 0.5), (0.6, 1.3), "plant"),
        _t("coffee_table", "free", "obstacle", (0.8, 1.2), (0.5, 0.7), (0.35, 0.45), "wood"),
        _t("footstool", "free", "obstacle", (0.4, 0.6), (0.35, 0.5), (0.35, 0.45), "fabric"),
        _t("low_box", "free", "obstacle", (0.3, 0.6), (0.3, 0.6), (0.2, 0.5), "bright"),
    )
}

# What each room type tries to hold: always-tried items, then optional ones (name, probability).
_ROOM_PLANS: dict[str, tuple[tuple[str, ...], tuple[tuple[str, float], ...]]] = {
    "living": (
        ("sofa", "tv_stand", "coffee_table"),
        (("armchair", 0.7), ("shelf", 0.6), ("plant", 0.4), ("side_table", 0.4), ("cabinet", 0.3)),
    ),
    "bedroom": (
        ("bed_double", "wardrobe"),
        (("nightstand", 0.7), ("desk", 0.4), ("shelf", 0.4), ("footstool", 0.3), ("plant", 0.2)),
    ),
    "kids": (
        ("bed_single", "shelf"),
        (("desk", 0.6), ("wardrobe", 0.5), ("low_box", 0.6), ("footstool", 0.3)),
    ),
    "kitchen": (
        ("counter", "fridge"),
        (("counter", 0.5), ("dining_table", 0.6), ("cabinet", 0.4), ("low_box", 0.3)),
    ),
    "dining": (
        ("dining_table", "cabinet"),
        (("shelf", 0.5), ("plant", 0.5), ("armchair", 0.3), ("side_table", 0.3)),
    ),
    "office": (
        ("desk", "shelf"),
        (("shelf", 0.5), ("cabinet", 0.5), ("armchair", 0.4), ("low_box", 0.4), ("plant", 0.3)),
    ),
    "bathroom": (("sink", "toilet"), (("bathtub", 0.6), ("cabinet", 0.3), ("low_box", 0.2))),
    "storage": (("shelf", "shelf"), (("cabinet", 0.6), ("low_box", 0.8), ("low_box", 0.5))),
    "corridor": ((), ()),
}
_LOW_ITEMS = ("low_box", "footstool", "coffee_table", "low_box")


@dataclass(frozen=True)
class _SizeParams:
    rooms: tuple[int, int]
    area_per_room: tuple[float, float]
    area: tuple[float, float]
    min_side: float
    corridor_p: float
    shapes: tuple[float, float, float]  # probabilities of rect, L, U
    optional_scale: float
    low_per_room: tuple[int, int]


_SIZE_PARAMS = {
    "full": _SizeParams(
        rooms=(3, 8),
        area_per_room=(15.0, 22.0),
        area=(55.0, 168.0),
        min_side=2.5,
        corridor_p=0.65,
        shapes=(0.45, 0.35, 0.2),
        optional_scale=1.0,
        low_per_room=(0, 2),
    ),
    "tiny": _SizeParams(
        rooms=(2, 3),
        area_per_room=(7.5, 10.0),
        area=(15.0, 30.0),
        min_side=2.0,
        corridor_p=0.0,
        shapes=(1.0, 0.0, 0.0),
        optional_scale=0.0,
        low_per_room=(1, 1),
    ),
}


def _hsv(h: float, s: float, v: float) -> tuple[float, float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0))
    return (round(r, 3), round(g, 3), round(b, 3), 1.0)


def _palette_color(rng: np.random.Generator, palette: str) -> tuple[float, float, float, float]:
    if palette == "wood":
        return _hsv(rng.uniform(0.05, 0.11), rng.uniform(0.35, 0.65), rng.uniform(0.3, 0.75))
    if palette == "fabric":
        return _hsv(rng.uniform(0.0, 1.0), rng.uniform(0.2, 0.6), rng.uniform(0.35, 0.8))
    if palette == "appliance":
        return _hsv(rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.08), rng.uniform(0.72, 0.95))
    if palette == "plant":
        return _hsv(rng.uniform(0.22, 0.4), rng.uniform(0.45, 0.8), rng.uniform(0.3, 0.6))
    return _hsv(rng.uniform(0.0, 1.0), rng.uniform(0.4, 0.75), rng.uniform(0.45, 0.9))


# --------------------------------------------------------------------------- layout


def _rect_area(r: tuple[float, float, float, float]) -> float:
    return (r[2] - r[0]) * (r[3] - r[1])


def _bsp(
    rng: np.random.Generator, rect: tuple[float, float, float, float], k: int, min_side: float
) -> list[tuple[float, float, float, float]] | None:
    """Split ``rect`` into ``k`` rectangles with sides >= ``min_side`` (None if impossible)."""
    leaves = [rect]
    while len(leaves) < k:
        cands = []
        for i, (x0, y0, x1, y1) in enumerate(leaves):
            w, h = x1 - x0, y1 - y0
            if max(w, h) >= 2.0 * min_side:
                cands.append(i)
        if not cands:
            return None
        weights = np.array([_rect_area(leaves[i]) ** 2 for i in cands])
        i = cands[int(rng.choice(len(cands), p=weights / weights.sum()))]
        x0, y0, x1, y1 = leaves.pop(i)
        w, h = x1 - x0, y1 - y0
        along_x = w >= h
        length = w if along_x else h
        lo, hi = max(min_side, 0.35 * length), min(length - min_side, 0.65 * length)
        if lo > hi:
            lo, hi = min_side, length - min_side
        cut = float(rng.uniform(lo, hi))
        if along_x:
            leaves += [(x0, y0, x0 + cut, y1), (x0 + cut, y0, x1, y1)]
        else:
            leaves += [(x0, y0, x1, y0 + cut), (x0, y0 + cut, x1, y1)]
    return leaves


def _partition(
    rng: np.random.Generator, length: float, k: int, min_side: float
) -> list[float] | None:
    """Random cut positions splitting ``[0, length]`` into ``k`` parts of at least ``min_side``."""
    slack = length - k * min_side
    if slack < 0:
        return None
    parts = min_side + slack * rng.dirichlet(np.full(k, 2.0))
    return [float(v) for v in np.cumsum(parts)[:-1]]


def _footprint(
    rng: np.random.Generator, p: _SizeParams, n_rooms: int
) -> tuple[str, list[tuple[float, float, float, float]]]:
    """The footprint rectangles (main rectangle first) for a target room count."""
    area = float(np.clip(n_rooms * rng.uniform(*p.area_per_room), *p.area))
    probs = np.array(p.shapes, dtype=np.float64)
    if n_rooms < 4:
        probs[2] = 0.0
    if n_rooms < 3:
        probs[1] = 0.0
    shape = ("rect", "L", "U")[int(rng.choice(3, p=probs / probs.sum()))]
    if shape == "rect":
        aspect = rng.uniform(1.0, 1.7)
        w = math.sqrt(area * aspect)
        return shape, [(0.0, 0.0, w, area / w)]
    main_share = rng.uniform(0.6, 0.75) if shape == "L" else rng.uniform(0.55, 0.7)
    a_main = area * main_share
    aspect = rng.uniform(1.3, 2.0)
    w = math.sqrt(a_main * aspect)
    h = a_main / w
    rects = [(0.0, 0.0, w, h)]
    if shape == "L":
        w2 = w * rng.uniform(0.35, 0.6)
        h2 = max((area - a_main) / w2, p.min_side)
        x0 = 0.0 if rng.random() < 0.5 else w - w2
        rects.append((x0, h, x0 + w2, h + h2))
    else:
        w2, w3 = w * rng.uniform(0.25, 0.35), w * rng.uniform(0.25, 0.35)
        a_wing = (area - a_main) / 2.0
        rects.append((0.0, h, w2, h + max(a_wing / w2, p.min_side)))
        rects.append((w - w3, h, w, h + max(a_wing / w3, p.min_side)))
    return shape, rects


def _split_main(
    rng: np.random.Generator, rect, k: int, p: _SizeParams, t: float
) -> list[_Room] | None:
    """Rooms of the main rectangle, with a corridor strip when it is big enough."""
    x0, y0, x1, y1 = rect
    w, h = x1 - x0, y1 - y0
    if k >= 4 and rng.random() < p.corridor_p:
        cw = rng.uniform(_CORRIDOR_MIN, _CORRIDOR_MAX) + t
        if h - cw >= 2 * p.min_side:
            mode = "middle"
            ha = rng.uniform(p.min_side, h - cw - p.min_side)
        elif h - cw >= p.min_side:
            mode = "edge"
            ha = h - cw if rng.random() < 0.5 else 0.0
        else:
            mode = None
        if mode is not None:
            rooms = [_Room(x0, y0 + ha, x1, y0 + ha + cw, kind="corridor", type="corridor")]
            sides = [(y0, y0 + ha), (y0 + ha + cw, y1)]
            sides = [s for s in sides if s[1] - s[0] > 1e-6]
            k_rest = k - 1
            if len(sides) == 2:
                per_side = int(w // p.min_side)
                lo_k, hi_k = max(1, k_rest - per_side), min(k_rest - 1, per_side)
                if lo_k > hi_k:
                    return None
                ka = int(rng.integers(lo_k, hi_k + 1))
                counts = [ka, k_rest - ka]
            else:
                counts = [k_rest]
            for (sy0, sy1), ks in zip(sides, counts):
                if ks < 1:
                    return None
                cuts = _partition(rng, w, ks, p.min_side)
                if cuts is None:
                    return None
                xs = [x0] + [x0 + c for c in cuts] + [x1]
                rooms += [_Room(xs[i], sy0, xs[i + 1], sy1) for i in range(ks)]
            return rooms
    leaves = _bsp(rng, rect, k, p.min_side)
    return None if leaves is None else [_Room(*r) for r in leaves]


def _transform_rooms(rng: np.random.Generator, rooms: list[_Room]) -> None:
    """Apply a random axis swap / mirror and move the house's lower-left corner to the origin."""
    swap, fx, fy = rng.random() < 0.5, rng.random() < 0.5, rng.random() < 0.5
    for r in rooms:
        x0, y0, x1, y1 = r.x0, r.y0, r.x1, r.y1
        if swap:
            x0, y0, x1, y1 = y0, x0, y1, x1
        if fx:
            x0, x1 = -x1, -x0
        if fy:
            y0, y1 = -y1, -y0
        r.x0, r.y0, r.x1, r.y1 = x0, y0, x1, y1
    mx, my = min(r.x0 for r in rooms), min(r.y0 for r in rooms)
    for r in rooms:
        r.x0, r.x1, r.y0, r.y1 = r.x0 - mx, r.x1 - mx, r.y0 - my, r.y1 - my


def _shared_edge(a: _Room, b: _Room, eps: float = 1e-6) -> tuple[str, float, float, float] | None:
    """``(axis, line, lo, hi)`` of the wall two rooms share, or None."""
    for la, lb in ((a.x1, b.x0), (a.x0, b.x1)):
        if abs(la - lb) < eps:
            lo, hi = max(a.y0, b.y0), min(a.y1, b.y1)
            if hi > lo + eps:
                return "y", la, lo, hi
    for la, lb in ((a.y1, b.y0), (a.y0, b.y1)):
        if abs(la - lb) < eps:
            lo, hi = max(a.x0, b.x0), min(a.x1, b.x1)
            if hi > lo + eps:
                return "x", la, lo, hi
    return None


def _doors(
    rng: np.random.Generator, rooms: list[_Room], t: float, extra_max: int
) -> list[_Door] | None:
    """A spanning tree of doors (plus extras); None when the rooms cannot all be joined."""
    margin = t / 2 + 0.12
    edges = []
    for i in range(len(rooms)):
        for j in range(i + 1, len(rooms)):
            e = _shared_edge(rooms[i], rooms[j])
            if e is not None and e[3] - e[2] >= _DOOR_MIN + 2 * margin:
                bonus = 0.6 if "corridor" in (rooms[i].kind, rooms[j].kind) else 0.0
                edges.append((float(rng.random()) - bonus, i, j, e))
    edges.sort(key=lambda x: x[0])
    parent = list(range(len(rooms)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    chosen, rest = [], []
    for e in edges:
        ri, rj = find(e[1]), find(e[2])
        if ri != rj:
            parent[ri] = rj
            chosen.append(e)
        else:
            rest.append(e)
    if len(chosen) != len(rooms) - 1:
        return None
    if rest and extra_max > 0:
        n_extra = min(int(rng.integers(0, extra_max + 1)), len(rest))
        for k in rng.permutation(len(rest))[:n_extra]:
            chosen.append(rest[int(k)])
    doors = []
    for _, i, j, (axis, line, lo, hi) in chosen:
        width = float(rng.uniform(_DOOR_MIN, min(_DOOR_MAX, hi - lo - 2 * margin)))
        center = float(rng.uniform(lo + margin + width / 2, hi - margin - width / 2))
        doors.append(_Door(i, j, axis, float(line), center, width))
        rooms[i].doors.append(len(doors) - 1)
        rooms[j].doors.append(len(doors) - 1)
    return doors


def _layout(
    rng: np.random.Generator, p: _SizeParams, n_rooms: int, t: float
) -> tuple[str, list[_Room], list[_Door]] | None:
    shape, rects = _footprint(rng, p, n_rooms)
    areas = np.array([(r[2] - r[0]) * (r[3] - r[1]) for r in rects])
    counts = np.ones(len(rects), dtype=int)
    for _ in range(n_rooms - len(rects)):  # give rooms to the rectangle with most area per room
        counts[int(np.argmax(areas / counts))] += 1
    rooms: list[_Room] = []
    for idx, (rect, k) in enumerate(zip(rects, counts)):
        part = (
            _split_main(rng, rect, int(k), p, t)
            if idx == 0
            else _bsp(rng, rect, int(k), p.min_side)
        )
        if part is None:
            return None
        rooms += [r if isinstance(r, _Room) else _Room(*r) for r in part]
    _transform_rooms(rng, rooms)
    extra = 0 if p.optional_scale == 0 else max(1, n_rooms // 3)
    doors = _doors(rng, rooms, t, extra)
    if doors is None:
        return None
    return shape, rooms, doors


# --------------------------------------------------------------------------- walls


def _subtract(lo: float, hi: float, cuts: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The pieces of ``[lo, hi]`` outside the intervals ``cuts``."""
    pieces, cur = [], lo
    for c0, c1 in sorted(cuts):
        if c0 > cur + 1e-6:
            pieces.append((cur, min(c0, hi)))
        cur = max(cur, c1)
    if hi > cur + 1e-6:
        pieces.append((cur, hi))
    return [pc for pc in pieces if pc[1] - pc[0] > 1e-6]


def _union(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for lo, hi in sorted(intervals):
        if out and lo <= out[-1][1] + 1e-6:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return [(a, b) for a, b in out]


def _intersect(
    a: list[tuple[float, float]], b: list[tuple[float, float]]
) -> list[tuple[float, float]]:
    out = []
    for a0, a1 in a:
        for b0, b1 in b:
            lo, hi = max(a0, b0), min(a1, b1)
            if hi > lo + 1e-6:
                out.append((lo, hi))
    return out


def _wall_box(
    axis: str, line: float, lo: float, hi: float, off0: float, off1: float, height: float, color
) -> Box:
    """A wall slab spanning ``[lo, hi]`` along ``axis`` and ``[line+off0, line+off1]`` across."""
    along_c, along_h = (lo + hi) / 2, (hi - lo) / 2
    across_c, across_h = line + (off0 + off1) / 2, abs(off1 - off0) / 2
    if axis == "x":
        center, half = (along_c, across_c, height / 2), (along_h, across_h, height / 2)
    else:
        center, half = (across_c, along_c, height / 2), (across_h, along_h, height / 2)
    return Box(center=center, half_extents=half, yaw=0.0, color=color, kind="wall")


def _walls(
    rooms: list[_Room], doors: list[_Door], t: float, height: float, outer_color
) -> list[Box]:
    """Inner wall faces per room (cut at doors) plus the closed outer shell."""
    boxes: list[Box] = []
    for r in rooms:
        # (axis, line, lo, hi, inward sign)
        sides = (
            ("x", r.y0, r.x0, r.x1, +1.0),
            ("y", r.x1, r.y0, r.y1, -1.0),
            ("x", r.y1, r.x0, r.x1, -1.0),
            ("y", r.x0, r.y0, r.y1, +1.0),
        )
        for axis, line, lo, hi, sign in sides:
            cuts = [
                (doors[d].center - doors[d].width / 2, doors[d].center + doors[d].width / 2)
                for d in r.doors
                if doors[d].axis == axis and abs(doors[d].line - line) < 1e-6
            ]
            for p0, p1 in _subtract(lo, hi, cuts):
                boxes.append(_wall_box(axis, line, p0, p1, 0.0, sign * t / 2, height, r.color))
    # Outer shell: the parts of room edges that only one room touches, merged per line.
    for axis in ("x", "y"):
        lines: dict[float, tuple[list, list]] = {}
        for r in rooms:
            # a room lies below (left of) the line of its top (right) edge and above its bottom
            below_line, above_line, span = (
                (r.y1, r.y0, (r.x0, r.x1)) if axis == "x" else (r.x1, r.x0, (r.y0, r.y1))
            )
            lines.setdefault(round(below_line, 6), ([], []))[0].append(span)
            lines.setdefault(round(above_line, 6), ([], []))[1].append(span)
        for line, (below, above) in sorted(lines.items()):
            ub, ua = _union(below), _union(above)
            both = _union(_intersect(ub, ua))
            for spans, sign in ((ub, +1.0), (ua, -1.0)):  # room below: outside is +, above: -
                for lo, hi in spans:
                    for p0, p1 in _subtract(lo, hi, both):
                        boxes.append(
                            _wall_box(
                                axis,
                                line,
                                p0 - t / 2,
                                p1 + t / 2,
                                0.0,
                                sign * t / 2,
                                height,
                                outer_color,
                            )
                        )
    return boxes


# --------------------------------------------------------------------------- furniture


def _overlap(a: tuple[float, ...], b: tuple[float, ...], gap: float = 0.0) -> bool:
    """Whether two oriented rectangles ``(cx, cy, hx, hy, yaw)`` overlap (separating axes)."""
    ax, ay, ahx, ahy, ayaw = a
    bx, by, bhx, bhy, byaw = b
    ahx, ahy = ahx + gap, ahy + gap
    ua = (math.cos(ayaw), math.sin(ayaw))
    va = (-ua[1], ua[0])
    ub = (math.cos(byaw), math.sin(byaw))
    vb = (-ub[1], ub[0])
    dx, dy = bx - ax, by - ay
    for nx, ny in (ua, va, ub, vb):
        ra = ahx * abs(ua[0] * nx + ua[1] * ny) + ahy * abs(va[0] * nx + va[1] * ny)
        rb = bhx * abs(ub[0] * nx + ub[1] * ny) + bhy * abs(vb[0] * nx + vb[1] * ny)
        if abs(dx * nx + dy * ny) >= ra + rb - 1e-9:
            return False
    return True


class _RoomRaster:
    """A raster of one room's floor used to keep its free space connected."""

    def __init__(
        self, interior: tuple[float, float, float, float], seeds: list[tuple[float, float]]
    ):
        x0, y0, x1, y1 = interior
        self.x0, self.y0 = x0, y0
        nx = max(int(math.ceil((x1 - x0) / _CHECK_RES)), 1)
        ny = max(int(math.ceil((y1 - y0) / _CHECK_RES)), 1)
        xs = x0 + (np.arange(nx) + 0.5) * _CHECK_RES
        ys = y0 + (np.arange(ny) + 0.5) * _CHECK_RES
        self.gx, self.gy = np.meshgrid(xs, ys)
        r = _CHECK_RADIUS
        self.free = (
            (self.gx >= x0 + r) & (self.gx <= x1 - r) & (self.gy >= y0 + r) & (self.gy <= y1 - r)
        )
        self.seeds = [
            (
                min(max(int((sy - y0) / _CHECK_RES), 0), ny - 1),
                min(max(int((sx - x0) / _CHECK_RES), 0), nx - 1),
            )
            for sx, sy in seeds
        ]

    def item_mask(self, item: tuple[float, ...]) -> np.ndarray:
        cx, cy, hx, hy, yaw = item
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = self.gx - cx, self.gy - cy
        lx = np.abs(c * dx + s * dy) - hx
        ly = np.abs(-s * dx + c * dy) - hy
        dist = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))
        return dist < _CHECK_RADIUS

    def accept(self, item: tuple[float, ...]) -> bool:
        """Block ``item`` if the room's free floor stays one connected region."""
        from scipy import ndimage

        free = self.free & ~self.item_mask(item)
        total = int(free.sum())
        if total == 0:
            return False
        labels, _ = ndimage.label(free)
        seed_labels = {int(labels[s]) for s in self.seeds}
        if 0 in seed_labels or len(seed_labels) > 1:
            return False
        if self.seeds:
            main = seed_labels.pop()
        else:
            main = int(np.argmax(np.bincount(labels.ravel())[1:])) + 1
        if int((labels == main).sum()) < 0.9 * total:
            return False
        self.free = free
        return True


def _door_zones(
    room: _Room, doors: list[_Door], t: float
) -> tuple[list[tuple[float, ...]], list[tuple[float, float]]]:
    """Clear zones (as rectangles ``(cx, cy, hx, hy, 0)``) and in-room seed points of its doors."""
    zones, seeds = [], []
    depth = t / 2 + _DOOR_CLEAR_DEPTH
    seed_depth = t / 2 + 0.3
    for d in room.doors:
        door = doors[d]
        half_w = door.width / 2 + _DOOR_CLEAR_SIDE
        if door.axis == "x":
            sign = 1.0 if abs(door.line - room.y0) < 1e-6 else -1.0
            zones.append((door.center, door.line + sign * depth / 2, half_w, depth / 2, 0.0))
            seeds.append((door.center, door.line + sign * seed_depth))
        else:
            sign = 1.0 if abs(door.line - room.x0) < 1e-6 else -1.0
            zones.append((door.line + sign * depth / 2, door.center, depth / 2, half_w, 0.0))
            seeds.append((door.line + sign * seed_depth, door.center))
    return zones, seeds


def _candidate(
    rng: np.random.Generator, it: _ItemType, interior: tuple[float, float, float, float]
) -> tuple[tuple[float, ...], float] | None:
    """A random pose ``(cx, cy, hx, hy, yaw)`` and height for one item, or None if it can't fit."""
    x0, y0, x1, y1 = interior
    w, d, h = rng.uniform(*it.w), rng.uniform(*it.d), float(rng.uniform(*it.h))
    if it.place == "wall":
        side = int(rng.integers(4))
        length = (x1 - x0) if side % 2 == 0 else (y1 - y0)
        if w > length - 0.05:
            return None
        pos = rng.uniform(w / 2, length - w / 2)
        off = _WALL_GAP + d / 2
        if side == 0:
            return (x0 + pos, y0 + off, w / 2, d / 2, 0.0), h
        if side == 2:
            return (x0 + pos, y1 - off, w / 2, d / 2, 0.0), h
        if side == 1:
            return (x1 - off, y0 + pos, d / 2, w / 2, 0.0), h
        return (x0 + off, y0 + pos, d / 2, w / 2, 0.0), h
    yaw = 0.0 if rng.random() < 0.35 else float(rng.uniform(0.0, math.pi))
    margin = _FREE_WALL_MARGIN if it.name not in ("low_box", "footstool") else 0.05
    # Bounding radius of the rotated footprint keeps it inside the room.
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    ex, ey = w / 2 * c + d / 2 * s, w / 2 * s + d / 2 * c
    lo_x, hi_x = x0 + margin + ex, x1 - margin - ex
    lo_y, hi_y = y0 + margin + ey, y1 - margin - ey
    if lo_x > hi_x or lo_y > hi_y:
        return None
    return (float(rng.uniform(lo_x, hi_x)), float(rng.uniform(lo_y, hi_y)), w / 2, d / 2, yaw), h


def _furnish(
    rng: np.random.Generator,
    room: _Room,
    doors: list[_Door],
    t: float,
    p: _SizeParams,
    budget: int,
) -> list[Box]:
    """Furniture and obstacles for one room (at most ``budget`` boxes)."""
    if room.kind == "corridor" or budget <= 0:
        return []
    interior = (room.x0 + t / 2, room.y0 + t / 2, room.x1 - t / 2, room.y1 - t / 2)
    ia = (interior[2] - interior[0]) * (interior[3] - interior[1])
    zones, seeds = _door_zones(room, doors, t)
    raster = _RoomRaster(interior, seeds)
    always, optional = _ROOM_PLANS[room.type]
    names = list(always)
    if p.optional_scale == 0.0:
        names = names[: 1 + int(rng.integers(2))]
    for name, prob in optional:
        if rng.random() < prob * p.optional_scale:
            names.append(name)
    n_low = int(rng.integers(p.low_per_room[0], p.low_per_room[1] + 1))
    names += [_LOW_ITEMS[int(rng.integers(len(_LOW_ITEMS)))] for _ in range(n_low)]
    placed: list[tuple[float, ...]] = []
    boxes: list[Box] = []
    covered = 0.0
    for name in names:
        if len(boxes) >= budget:
            break
        it = _ITEMS[name]
        for _ in range(_ITEM_ATTEMPTS):
            cand = _candidate(rng, it, interior)
            if cand is None:
                continue
            item, h = cand
            area = 4 * item[2] * item[3]
            if covered + area > _MAX_COVER * ia:
                continue
            if any(_overlap(item, z) for z in zones):
                continue
            if any(_overlap(item, o, gap=_ITEM_GAP) for o in placed):
                continue
            if not raster.accept(item):
                continue
            placed.append(item)
            covered += area
            cx, cy, hx, hy, yaw = item
            boxes.append(
                Box(
                    center=(cx, cy, h / 2),
                    half_extents=(hx, hy, h / 2),
                    yaw=yaw,
                    color=_palette_color(rng, it.palette),
                    kind=it.kind,
                )
            )
            break
    return boxes


_TYPES_BY_SIZE = (  # (max area m^2, types to draw from)
    (7.5, ("bathroom", "storage", "bathroom")),
    (12.0, ("kids", "office", "bathroom", "kitchen", "bedroom")),
    (1e9, ("bedroom", "kitchen", "dining", "office", "bedroom", "kids")),
)


def _assign_types(rng: np.random.Generator, rooms: list[_Room]) -> None:
    normal = [i for i, r in enumerate(rooms) if r.kind != "corridor"]
    largest = max(normal, key=lambda i: rooms[i].area)
    for i in normal:
        r = rooms[i]
        if i == largest:
            r.type = "living"
            continue
        for max_area, types in _TYPES_BY_SIZE:
            if r.area <= max_area:
                r.type = types[int(rng.integers(len(types)))]
                break


def _round_box(b: Box) -> Box:
    return Box(
        center=tuple(round(float(v), 4) for v in b.center),
        half_extents=tuple(round(float(v), 4) for v in b.half_extents),
        yaw=round(float(b.yaw), 4),
        color=b.color,
        kind=b.kind,
    )


# --------------------------------------------------------------------------- public


def _room_range(seed: Any, size: str, min_rooms: int | None, max_rooms: int | None) -> tuple[int, int]:
    """The checked seed, size and room range of :func:`generate_house`: ``(min, max)`` rooms."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if size not in _SIZE_PARAMS:
        raise ValueError(f"unknown size {size!r}; valid sizes: {', '.join(SIZES)}")
    base = _SIZE_PARAMS[size]
    lo = base.rooms[0] if min_rooms is None else int(min_rooms)
    hi = base.rooms[1] if max_rooms is None else int(max_rooms)
    if not 1 <= lo <= hi <= 12:
        raise ValueError(
            f"need 1 <= min_rooms <= max_rooms <= 12, got min_rooms={lo}, max_rooms={hi}"
        )
    return lo, hi


def _metadata(
    seed: int, size: str, shape: str, rooms: list[Any], doors: list[Any], t: float, n_walls: int, n_boxes: int
) -> dict[str, Any]:
    """The ``metadata`` of a generated house (see :func:`generate_house`)."""
    return {
        "generator": "sb3_egonav.scenes.procedural",
        "version": GENERATOR_VERSION,
        "seed": int(seed),
        "size": size,
        "shape": shape,
        "num_rooms": len(rooms),
        "rooms": [
            {"rect": (r.x0, r.y0, r.x1, r.y1), "kind": r.kind, "type": r.type} for r in rooms
        ],
        "doors": [
            {
                "rooms": (d.a, d.b),
                "axis": d.axis,
                "center": (d.center, d.line) if d.axis == "x" else (d.line, d.center),
                "width": d.width,
            }
            for d in doors
        ],
        "footprint_area": float(sum(r.area for r in rooms)),
        "interior_area": float(sum((r.x1 - r.x0 - t) * (r.y1 - r.y0 - t) for r in rooms)),
        "wall_thickness": t,
        "num_walls": n_walls,
        "num_boxes": n_boxes,
    }


def generate_house(
    seed: int,
    scene_id: str | None = None,
    *,
    min_rooms: int | None = None,
    max_rooms: int | None = None,
    size: str = "full",
) -> SceneSpec:
    """Generate a procedural house, deterministically from ``seed``.

    Args:
        seed: non-negative integer seed; the same seed (and arguments) give an equal scene.
        scene_id: the scene's name (default ``"house_<seed>"``, or ``"tiny_house_<seed>"``).
        min_rooms: fewest rooms (corridor included). Default 3 (``"full"``) or 2 (``"tiny"``).
        max_rooms: most rooms. Default 8 (``"full"``) or 3 (``"tiny"``); at most 12.
        size: ``"full"`` (about 55-170 m^2 of footprint, 3-8 rooms) or ``"tiny"`` (2-3 small
            rooms, about 15-30 m^2, a few items; for fast tests).

    Returns:
        A :class:`SceneSpec` with walls (``kind="wall"``), furniture against walls
        (``"furniture"``) and free-standing or low items (``"obstacle"``); ``floor_regions`` are
        the footprint rectangles (wall centre lines), ``bounds`` the house plus 0.5 m.
        ``metadata`` holds ``generator``, ``version``, ``seed``, ``size``, ``shape``,
        ``num_rooms``, ``rooms`` (rectangles and types), ``doors`` (centre, width, axis),
        ``footprint_area``, ``interior_area``, ``wall_thickness`` and ``num_boxes``.

    Raises:
        TypeError: if ``seed`` is not an integer.
        ValueError: on a bad ``size``, a negative seed or a bad room range, or when no layout
            could be made within the attempt budget.
    """
    lo, hi = _room_range(seed, size, min_rooms, max_rooms)
    p = _SIZE_PARAMS[size]
    rng = np.random.Generator(np.random.PCG64(int(seed)))
    wall_height = float(rng.uniform(2.4, 3.0))
    t = float(rng.uniform(0.10, 0.15))
    n_rooms = int(rng.integers(lo, hi + 1))
    result = None
    for _ in range(_MAX_LAYOUT_ATTEMPTS):
        result = _layout(rng, p, n_rooms, t)
        if result is not None:
            break
    if result is None:
        raise ValueError(
            f"generate_house(seed={seed}, size={size!r}): no layout with {n_rooms} rooms "
            f"after {_MAX_LAYOUT_ATTEMPTS} attempts"
        )
    shape, rooms, doors = result

    hues = (rng.permutation(len(rooms)) + rng.uniform(0, 1)) / len(rooms)
    for r, hue in zip(rooms, hues):
        r.color = _hsv(float(hue), rng.uniform(0.08, 0.32), rng.uniform(0.62, 0.9))
    _assign_types(rng, rooms)
    outer_color = _hsv(rng.uniform(0, 1), 0.1, 0.7)
    boxes = _walls(rooms, doors, t, wall_height, outer_color)
    n_walls = len(boxes)
    for ri in rng.permutation(len(rooms)):
        boxes += _furnish(rng, rooms[int(ri)], doors, t, p, _MAX_BOXES - len(boxes))
    # Walls keep full precision so that back-to-back faces meet exactly; items are rounded.
    boxes = [b if b.kind == "wall" else _round_box(b) for b in boxes]

    x0 = min(r.x0 for r in rooms) - t / 2
    y0 = min(r.y0 for r in rooms) - t / 2
    x1 = max(r.x1 for r in rooms) + t / 2
    y1 = max(r.y1 for r in rooms) + t / 2
    bounds = (round(x0 - 0.5, 4), round(y0 - 0.5, 4), round(x1 + 0.5, 4), round(y1 + 0.5, 4))
    regions = _union_rects(rooms)
    if rng.random() < 0.6:
        floor_color = _hsv(rng.uniform(0.05, 0.11), rng.uniform(0.25, 0.55), rng.uniform(0.35, 0.7))
    else:
        floor_color = _hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.12), rng.uniform(0.45, 0.8))
    metadata = _metadata(seed, size, shape, rooms, doors, t, n_walls, len(boxes))
    if scene_id is None:
        scene_id = f"house_{seed}" if size == "full" else f"tiny_house_{seed}"
    return SceneSpec(
        scene_id=scene_id,
        bounds=bounds,
        boxes=tuple(boxes),
        floor_regions=regions,
        wall_height=round(wall_height, 4),
        floor_color=floor_color,
        metadata=metadata,
    )


def _union_rects(rooms: list[_Room]) -> tuple[tuple[float, float, float, float], ...]:
    """Footprint rectangles: the rooms merged greedily where two share a full edge."""
    rects = [(r.x0, r.y0, r.x1, r.y1) for r in rooms]
    merged = True
    while merged:
        merged = False
        for i in range(len(rects)):
            for j in range(i + 1, len(rects)):
                a, b = rects[i], rects[j]
                same_x = abs(a[0] - b[0]) < 1e-6 and abs(a[2] - b[2]) < 1e-6
                same_y = abs(a[1] - b[1]) < 1e-6 and abs(a[3] - b[3]) < 1e-6
                touch_y = abs(a[3] - b[1]) < 1e-6 or abs(b[3] - a[1]) < 1e-6
                touch_x = abs(a[2] - b[0]) < 1e-6 or abs(b[2] - a[0]) < 1e-6
                if (same_x and touch_y) or (same_y and touch_x):
                    rects[i] = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                    rects.pop(j)
                    merged = True
                    break
            if merged:
                break
    return tuple(tuple(round(float(v), 4) for v in r) for r in rects)

"""Scene families that break an orbit, for the planner benchmark's inspection mode: a courtyard
building, a cluster of buildings that hide each other, an arcade whose back wall and ceiling sit under a roof,
a tall tower on a low annex, a house among tall trees. Each hides surfaces that one circle at one elevation
cannot see closely enough; every dimension is drawn from the seed, so seeds 0..k train and unseen seeds test.

Each builds around the origin; ``place_target`` rotates and centres it (trees of the grove move with it).
"""

from __future__ import annotations

import math

import numpy as np

from flightsim.scenes.builder import MeshBuilder
from flightsim.scenes.parts import gable_roof, tree

WALLS = ("plaster", "brick", "stone", "concrete", "limestone")


def facade_windows(b: MeshBuilder, p0: tuple[float, float], p1: tuple[float, float], yaw: float, z0: float,
                   z1: float, inst: int, spacing: float = 2.6, floor: float = 3.0, door: bool = False,
                   rng: np.random.Generator | None = None) -> None:
    """Windows along the wall segment p0 → p1 (plan view) facing ``yaw``, one row per floor between z0 and z1."""
    p0a, p1a = np.asarray(p0, float), np.asarray(p1, float)
    length = float(np.linalg.norm(p1a - p0a))
    n = int(length // spacing)
    if n < 1:
        return
    door_i = int(rng.integers(0, n)) if door and rng is not None else -1
    for i in range(n):
        x, y = p0a + (p1a - p0a) * (i + 0.5) / n
        for k, z in enumerate(np.arange(z0 + floor * 0.5, z1 - 0.9, floor)):
            if k == 0 and i == door_i:
                nrm = np.array([math.cos(yaw), math.sin(yaw)])
                c = np.array([x, y]) + nrm * 0.05
                t = np.array([-nrm[1], nrm[0]])
                lo, hi = c - 0.6 * t - 0.05 * nrm, c + 0.6 * t + 0.05 * nrm
                b.box([min(lo[0], hi[0]), min(lo[1], hi[1]), z0], [max(lo[0], hi[0]), max(lo[1], hi[1]), z0 + 2.2],
                      "timber", inst, (0.8, 0.7, 0.6))
                continue
            b.window([x, y, z], 1.0, 1.2, yaw, inst)


def block(b: MeshBuilder, rng: np.random.Generator, x0: float, x1: float, y0: float, y1: float, h: float,
          inst: int, material: str, roof: str = "flat", sides: tuple[bool, bool, bool, bool] = (True,) * 4,
          z0: float = 0.0) -> float:
    """A walled box [x0,x1]×[y0,y1]×[z0,h] with windows on the chosen sides (−y, +x, +y, −x) and a flat roof
    with a parapet or a gable roof (ridge along x); returns the top height."""
    tint = tuple(rng.uniform(0.9, 1.08, 3))
    b.box([x0, y0, z0], [x1, y1, h], material, inst, tint)
    walls = [((x0, y0), (x1, y0), -math.pi / 2), ((x1, y0), (x1, y1), 0.0), ((x1, y1), (x0, y1), math.pi / 2),
             ((x0, y1), (x0, y0), math.pi)]
    for k, ((p0, p1, yaw), on) in enumerate(zip(walls, sides, strict=True)):
        if on:
            facade_windows(b, p0, p1, yaw, z0, h, inst, door=k == 0 and z0 == 0.0, rng=rng)
    if roof == "gable":
        return gable_roof(b, x0, x1, y0, y1, h, math.radians(rng.uniform(30, 45)), rng.uniform(0.3, 0.6),
                          str(rng.choice(["roof_tiles", "shingles", "slate"])), inst, gable=material,
                          gable_tint=tint)
    t = 0.3
    for lo, hi in (([x0, y0, h], [x1, y0 + t, h + 0.8]), ([x0, y1 - t, h], [x1, y1, h + 0.8]),
                   ([x0, y0, h], [x0 + t, y1, h + 0.8]), ([x1 - t, y0, h], [x1, y1, h + 0.8])):
        b.box(lo, hi, "limestone", inst)
    b.box([x0 + t, y0 + t, h], [x1 - t, y1 - t, h + 0.05], "gravel", inst)
    return h + 0.8


def build_courtyard(b: MeshBuilder, rng: np.random.Generator, inst: int) -> None:
    """A U (open on +x) or a closed ring of wings around a paved courtyard: the inner facades are seen closely
    only from over the courtyard, at a high elevation and a short range."""
    X, Y = rng.uniform(10, 14), rng.uniform(9, 12)
    w, h = rng.uniform(4.0, 5.5), rng.uniform(6.5, 10.0)
    mat = str(rng.choice(WALLS))
    ring = rng.random() < 0.5
    block(b, rng, -X, X, Y - w, Y, h, inst, mat)                     # north wing
    block(b, rng, -X, X, -Y, -Y + w, h, inst, mat)                   # south wing
    block(b, rng, -X, -X + w, -Y + w, Y - w, h, inst, mat, sides=(False, True, False, True))  # west wing
    if ring:
        block(b, rng, X - w, X, -Y + w, Y - w, h, inst, mat, sides=(False, True, False, True))
    x_end = X - w if ring else X
    b.quad([-X + w, -Y + w, 0.02], [x_end, -Y + w, 0.02], [x_end, Y - w, 0.02], [-X + w, Y - w, 0.02], "paving", 0)
    # a low fountain in the courtyard: something to see down there
    b.cylinder(((x_end - X + w) / 2, 0.0), 0.0, 0.7, 1.4, 1.4, 12, "stone", inst)


def build_cluster(b: MeshBuilder, rng: np.random.Generator, inst: int) -> None:
    """3–5 buildings of different heights with 2.5–5 m alleys between them: each hides the others' facades."""
    n = int(rng.integers(3, 6))
    rects: list[tuple[float, float, float, float]] = []
    gap_min, gap_max = 2.5, 5.0
    for _ in range(400):
        if len(rects) == n:
            break
        L, W = rng.uniform(6, 10), rng.uniform(5, 8)
        if rng.random() < 0.5:
            L, W = W, L
        if not rects:
            cx, cy = 0.0, 0.0
        else:  # next to a random existing building, across an alley
            ax0, ax1, ay0, ay1 = rects[int(rng.integers(len(rects)))]
            side = int(rng.integers(4))
            gap = rng.uniform(gap_min, gap_max)
            if side in (0, 1):
                cx = ax1 + gap + L / 2 if side == 0 else ax0 - gap - L / 2
                cy = rng.uniform(ay0, ay1)
            else:
                cy = ay1 + gap + W / 2 if side == 2 else ay0 - gap - W / 2
                cx = rng.uniform(ax0, ax1)
        r = (cx - L / 2, cx + L / 2, cy - W / 2, cy + W / 2)
        if all(r[1] + gap_min <= o[0] or o[1] + gap_min <= r[0] or r[3] + gap_min <= o[2] or o[3] + gap_min <= r[2]
               for o in rects):
            rects.append(r)
    for x0, x1, y0, y1 in rects:
        h = rng.uniform(4.5, 13.0)
        block(b, rng, x0, x1, y0, y1, h, inst, str(rng.choice(WALLS)), roof="gable" if rng.random() < 0.5 else "flat")


def build_arcade(b: MeshBuilder, rng: np.random.Generator, inst: int) -> None:
    """A long building whose upper floors overhang an arcade on one or both long sides: the recessed ground-floor
    wall and the arcade's ceiling lie under a roof and are seen only from low, close views."""
    L, W = rng.uniform(16, 22), rng.uniform(7, 9)
    depth, z_arc = rng.uniform(3.0, 4.0), rng.uniform(3.2, 4.0)
    h = z_arc + rng.uniform(3.0, 6.0)
    mat = str(rng.choice(WALLS))
    both = rng.random() < 0.4
    y_lo = -W / 2 - depth
    y_hi = W / 2 + depth if both else W / 2
    b.box([-L / 2, -W / 2, 0], [L / 2, W / 2, z_arc], mat, inst)  # the recessed ground floor
    facade_windows(b, (-L / 2, -W / 2), (L / 2, -W / 2), -math.pi / 2, 0.0, z_arc, inst, spacing=3.0,
                   floor=z_arc, door=True, rng=rng)
    if both:
        facade_windows(b, (L / 2, W / 2), (-L / 2, W / 2), math.pi / 2, 0.0, z_arc, inst, spacing=3.0, floor=z_arc)
    top = block(b, rng, -L / 2, L / 2, y_lo, y_hi, h, inst, mat, roof="gable", z0=z_arc)
    del top
    b.box([-L / 2, y_lo, z_arc - 0.35], [L / 2, y_lo + 0.3, z_arc], "limestone", inst)  # the arcade's lintel
    n = max(4, int(L // 3.0))
    for s, y_face in ((-1, -W / 2),) + (((1, W / 2),) if both else ()):
        yc = y_face + s * (depth - 0.35)
        for x in np.linspace(-L / 2 + 0.4, L / 2 - 0.4, n + 1):
            b.cylinder((x, yc), 0.0, z_arc, 0.28, 0.24, 10, "limestone", inst)
        # shop signs on the back wall, under the roof
        for x in np.linspace(-L / 2 + 1.5, L / 2 - 1.5, n):
            b.box([x - 0.5, y_face + s * 0.02 - 0.03, z_arc - 0.9], [x + 0.5, y_face + s * 0.02 + 0.03, z_arc - 0.5],
                  "paint", inst, tuple(rng.uniform(0.6, 1.2, 3)))


def build_annex_tower(b: MeshBuilder, rng: np.random.Generator, inst: int) -> None:
    """A tall tower at one end of a low annex: an orbit at one elevation sees either the tower's top or the
    annex's walls closely, never both."""
    H, s = rng.uniform(22, 32), rng.uniform(4.5, 6.0)
    L, W, h = rng.uniform(12, 18), rng.uniform(7, 9), rng.uniform(3.5, 5.0)
    mat = str(rng.choice(WALLS))
    block(b, rng, -L / 2, L / 2, -W / 2, W / 2, h, inst, mat, roof="gable")
    x0 = L / 2 - 0.5
    tx0, tx1 = x0, x0 + s
    block(b, rng, tx0, tx1, -s / 2, s / 2, H, inst, str(rng.choice(WALLS)), roof="flat")
    b.cylinder(((tx0 + tx1) / 2, 0.0), H + 0.8, H + 0.8 + s * rng.uniform(0.8, 1.5), s * 0.7, 0.05, 4, "slate", inst,
               phase=math.pi / 4)


def build_grove(b: MeshBuilder, rng: np.random.Generator, inst: int) -> None:
    """A house among 6–10 tall trees standing 2.5–7 m from its walls: the crowns hide parts of the facades and
    roof from most directions, so the views that see them closely are few and scattered."""
    L, W, h = rng.uniform(9, 13), rng.uniform(7, 9), rng.uniform(5.5, 7.5)
    block(b, rng, -L / 2, L / 2, -W / 2, W / 2, h, inst, str(rng.choice(WALLS)), roof="gable")
    n = int(rng.integers(6, 11))
    for k in range(n):
        a = (k + rng.uniform(-0.3, 0.3)) * 2 * math.pi / n
        d = rng.uniform(2.5, 7.0)
        # the distance is from the wall: walk out from the centre to the box edge first
        cx, cy = math.cos(a), math.sin(a)
        t_edge = min(L / 2 / max(abs(cx), 1e-6), W / 2 / max(abs(cy), 1e-6))
        tree(b, rng, (t_edge + d) * cx, (t_edge + d) * cy, rng.uniform(12.0, 18.0))


FAMILIES = {
    "courtyard": build_courtyard, "cluster": build_cluster, "arcade": build_arcade,
    "annex_tower": build_annex_tower, "grove": build_grove,
}

"""The four houses of the classic families: tavern, chalet, temple, ruin. Each builds around the origin with
its long axis along x; ``place_target`` rotates and centres it."""

from __future__ import annotations

import math

import numpy as np

from flightsim.scenes.builder import MeshBuilder, rot_z
from flightsim.scenes.parts import gable_roof, wall_frame


def build_tavern(b: MeshBuilder, rng: np.random.Generator, inst: int) -> None:
    L, W = rng.uniform(10, 14), rng.uniform(7, 9)
    h1, h2, plinth = rng.uniform(2.8, 3.3), rng.uniform(2.6, 3.0), rng.uniform(0.4, 0.7)
    jetty = rng.uniform(0.2, 0.4)
    lower = rng.choice(["stone", "brick", "plaster"])
    b.box([-L / 2 - 0.06, -W / 2 - 0.06, 0], [L / 2 + 0.06, W / 2 + 0.06, plinth], "stone", inst)
    z1 = plinth + h1
    b.box([-L / 2, -W / 2, plinth], [L / 2, W / 2, z1], str(lower), inst)
    X, Y = L / 2 + jetty, W / 2 + jetty
    z2 = z1 + h2
    ptint = tuple(rng.uniform(0.9, 1.08, 3))
    b.box([-X, -Y, z1], [X, Y, z2], "plaster", inst, ptint)
    # jetty beam ends under the overhang
    for x in np.arange(-L / 2 + 0.4, L / 2, 0.9):
        for s in (-1, 1):
            b.box([x - 0.08, s * (W / 2) - 0.01 if s > 0 else -Y, z1 - 0.22], [x + 0.08, Y if s > 0 else -W / 2 + 0.01,
                  z1], "beam", inst)
    # half-timbering on the long sides, windows in alternate bays
    for s in (-1, 1):
        bays = wall_frame(b, rng, -X, X, s * Y, z1, z2, s, inst)
        for i, (a, c) in enumerate(bays):
            if i % 2 == 1 or rng.random() < 0.3:
                b.window([(a + c) / 2, s * Y, z1 + h2 * 0.55], min(0.9, (c - a) * 0.6), 1.0,
                         math.pi / 2 * s, inst, sill=False)
        # ground floor windows and a door on the front
        n = max(2, int(L / 2.6))
        door_i = int(rng.integers(0, n)) if s < 0 else -1
        for i in range(n):
            x = -L / 2 + (i + 0.5) * L / n
            if i == door_i:
                b.box([x - 0.6, s * W / 2 - 0.05, plinth], [x + 0.6, s * W / 2 + 0.08, plinth + 2.2], "timber",
                      inst, (0.8, 0.7, 0.6))
                b.beam([x - 0.75, s * W / 2 + 0.1, plinth + 2.3], [x + 0.75, s * W / 2 + 0.1, plinth + 2.3], 0.2,
                       0.15, "beam", inst)
            else:
                b.window([x, s * W / 2, plinth + h1 * 0.5], 1.0, 1.2, math.pi / 2 * s, inst, shutters=None)
    # gable ends: half-timbering follows the same pattern on x-facing walls (built as a rotated long wall)
    for s in (-1, 1):
        m = b.mark()
        bays = wall_frame(b, rng, -Y, Y, 0.0, z1, z2, 1.0, inst, braces=True)
        mid = bays[len(bays) // 2]
        b.window([(mid[0] + mid[1]) / 2, 0.0, z1 + h2 * 0.55], 0.8, 1.0, math.pi / 2, inst, sill=False)
        R = rot_z(-math.pi / 2 if s > 0 else math.pi / 2)
        b.transform_since(m, R, np.array([s * X, 0.0, 0.0]))
        n = max(2, int(W / 2.6))
        for i in range(n):
            y = -W / 2 + (i + 0.5) * W / n
            b.window([s * L / 2, y, plinth + h1 * 0.5], 0.9, 1.1, 0.0 if s > 0 else math.pi, inst)
    pitch = math.radians(rng.uniform(40, 52))
    zr = gable_roof(b, -X, X, -Y, Y, z2, pitch, rng.uniform(0.4, 0.7), "roof_tiles", inst, gable="plaster",
                    gable_tint=ptint)
    # gable king posts
    for s in (-1, 1):
        b.beam([s * (X + 0.04), 0, z2], [s * (X + 0.04), 0, zr - 0.2], 0.18, 0.1, "beam", inst,
               normal=[1, 0, 0])
    # chimney and dormer
    cx = rng.uniform(-L / 3, L / 3)
    b.box([cx - 0.4, -0.4 + Y * 0.3, z2], [cx + 0.4, 0.4 + Y * 0.3, zr + 1.0], "brick", inst)
    b.box([cx - 0.5, -0.5 + Y * 0.3, zr + 1.0], [cx + 0.5, 0.5 + Y * 0.3, zr + 1.15], "stone", inst)


def _balcony(b: MeshBuilder, x0: float, x1: float, y: float, z: float, depth: float, nrm_y: float, inst: int,
             spacing: float = 0.16) -> None:
    """Balcony along x on the wall at y: slab, brackets, balusters (many thin boards), handrail."""
    yo = y + nrm_y * depth
    b.box([x0, min(y, yo), z - 0.15], [x1, max(y, yo), z], "timber", inst)
    for x in np.arange(x0 + 0.3, x1, 1.2):
        b.beam([x, y, z - 0.9], [x, yo * 0.9 + y * 0.1, z - 0.15], 0.12, 0.12, "beam", inst)
    for x in np.arange(x0 + 0.05, x1, spacing):
        b.box([x, yo - nrm_y * 0.06 - 0.02, z], [x + 0.09, yo - nrm_y * 0.06 + 0.02, z + 1.0], "timber", inst)
    for xe in (x0, x1):
        for t in np.arange(0.1, depth, spacing):
            yy = y + nrm_y * t
            b.box([xe - 0.02 if xe == x0 else xe - 0.04, yy - 0.045, z], [xe + 0.04 if xe == x0 else xe + 0.02,
                  yy + 0.045, z + 1.0], "timber", inst)
    b.box([x0, min(yo, yo - nrm_y * 0.12), z + 1.0], [x1, max(yo, yo - nrm_y * 0.12), z + 1.08], "beam", inst)


def build_chalet(b: MeshBuilder, rng: np.random.Generator, inst: int) -> None:
    L, W = rng.uniform(9, 12), rng.uniform(8, 10)
    h0, h1, h2 = rng.uniform(2.6, 3.0), rng.uniform(2.6, 2.9), rng.uniform(2.4, 2.7)
    shutter = str(rng.choice(["paint", "timber"]))
    stint = tuple(rng.uniform(0.6, 1.4, 3))
    # stone base storey, two timber storeys (the ridge runs along y: gables face ±x, balconies on them)
    b.box([-L / 2, -W / 2, 0], [L / 2, W / 2, h0], "stone", inst)
    b.box([-L / 2 + 0.05, -W / 2 + 0.05, h0], [L / 2 - 0.05, W / 2 - 0.05, h0 + h1 + h2], "timber", inst)
    b.box([-L / 2 - 0.05, -W / 2 - 0.05, h0 - 0.12], [L / 2 + 0.05, W / 2 + 0.05, h0 + 0.05], "beam", inst)
    zf = [h0, h0 + h1]
    for z in zf[1:]:
        b.box([-L / 2, -W / 2, z - 0.08], [L / 2, W / 2, z + 0.08], "beam", inst)
    # windows with shutters and flower boxes on every floor and side
    for side in range(4):
        yaw = side * math.pi / 2
        along = W if side % 2 == 0 else L
        off = L / 2 if side % 2 == 0 else W / 2
        nrm = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        t = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        for fi, (z0, h) in enumerate(((0.0, h0), (h0, h1), (h0 + h1, h2))):
            n = max(2, int(along / 2.4))
            for i in range(n):
                s = -along / 2 + (i + 0.5) * along / n
                c = nrm * off + t * s + np.array([0, 0, z0 + h * 0.5])
                if fi == 0 and side == 1 and i == n // 2:
                    b.box(c - t * 0.6 - [0, 0, h * 0.5] + nrm * 0.0, c + t * 0.6 + [0, 0, 0.7] + nrm * 0.08,
                          "timber", inst, (0.7, 0.55, 0.45))
                    continue
                b.window(c, 0.9, 1.1, yaw, inst, shutters=shutter, shutter_tint=stint)
                if fi > 0:
                    fb = c - [0, 0, 0.75] + nrm * 0.15
                    b.box(fb - t * 0.55 - nrm * 0.1 - [0, 0, 0.12], fb + t * 0.55 + nrm * 0.1 + [0, 0, 0.12],
                          "paint", inst, stint)
                    b.blob(fb + [0, 0, 0.2], (0.55, 0.18, 0.18), "foliage", rng, inst,
                           tuple(rng.choice([(1.6, 0.5, 0.5), (1.0, 1.0, 1.0), (1.7, 1.5, 0.6)])), 0.3, 1)
    # balconies on both gable ends and one long side
    for s in (-1, 1):
        m = b.mark()
        _balcony(b, -W / 2 - 0.3, W / 2 + 0.3, 0.0, zf[1], 1.3, 1.0, inst)
        _balcony(b, -W / 3, W / 3, 0.0, zf[1] + h1 * 0.95, 1.0, 1.0, inst)
        b.transform_since(m, rot_z(-math.pi / 2 if s > 0 else math.pi / 2), np.array([s * L / 2, 0.0, 0.0]))
    _balcony(b, -L / 2 + 0.5, L / 2 - 0.5, -W / 2, zf[1], 1.1, -1.0, inst)
    # low wide roof (ridge along y) with large overhang, brackets, chimney
    pitch = math.radians(rng.uniform(22, 30))
    top = h0 + h1 + h2
    m = b.mark()
    zr = gable_roof(b, -W / 2, W / 2, -L / 2, L / 2, top, pitch, rng.uniform(1.2, 1.6), "shingles", inst,
                    gable="timber")
    b.transform_since(m, rot_z(math.pi / 2), np.zeros(3))
    for s in (-1, 1):
        for y in np.linspace(-W / 2 + 0.3, W / 2 - 0.3, 5):
            b.beam([s * L / 2, y, top - 1.0], [s * (L / 2 + 1.0), y, top - 0.05], 0.14, 0.14, "beam", inst)
        # carved gable boards
        for k in range(1, 4):
            zz = top + (zr - top) * k / 4
            half = (W / 2) * (1 - k / 4)
            b.beam([s * (L / 2 + 0.05), -half, zz], [s * (L / 2 + 0.05), half, zz], 0.12, 0.08, "beam", inst,
                   normal=[1, 0, 0])
    cy = rng.uniform(-W / 4, W / 4)
    b.box([L / 5 - 0.45, cy - 0.45, top], [L / 5 + 0.45, cy + 0.45, zr + 1.0], "stone", inst)
    b.box([L / 5 - 0.6, cy - 0.6, zr + 1.0], [L / 5 + 0.6, cy + 0.6, zr + 1.12], "slate", inst)


def build_temple(b: MeshBuilder, rng: np.random.Generator, inst: int) -> None:
    L, W = rng.uniform(14, 20), rng.uniform(8, 11)
    mat = str(rng.choice(["marble", "limestone"]))
    steps = 3
    sh = rng.uniform(0.3, 0.4)
    for i in range(steps):
        d = (steps - i) * 0.45
        b.box([-L / 2 - d, -W / 2 - d, i * sh], [L / 2 + d, W / 2 + d, (i + 1) * sh], mat, inst)
    z0 = steps * sh
    col_h = rng.uniform(5.0, 7.0)
    r = rng.uniform(0.38, 0.5)
    nx, ny = max(4, round(L / 2.3)), max(3, round(W / 2.3))
    xs = np.linspace(-L / 2 + 0.6, L / 2 - 0.6, nx)
    ys = np.linspace(-W / 2 + 0.6, W / 2 - 0.6, ny)
    cols = [(x, y) for x in xs for y in (ys[0], ys[-1])] + [(x, y) for x in (xs[0], xs[-1]) for y in ys[1:-1]]
    for x, y in cols:
        b.cylinder((x, y), z0, z0 + 0.25, r * 1.25, r * 1.2, 16, mat, inst)
        b.cylinder((x, y), z0 + 0.25, z0 + col_h - 0.35, r, r * 0.85, 16, mat, inst)
        b.cylinder((x, y), z0 + col_h - 0.35, z0 + col_h - 0.15, r * 0.9, r * 1.2, 16, mat, inst)
        b.box([x - r * 1.35, y - r * 1.35, z0 + col_h - 0.15], [x + r * 1.35, y + r * 1.35, z0 + col_h], mat, inst)
    # cella with a dark doorway
    cl, cw = L * 0.6, W * 0.55
    b.box([-cl / 2, -cw / 2, z0], [cl / 2, cw / 2, z0 + col_h], mat, inst, (0.95, 0.93, 0.9))
    b.box([cl / 2 - 0.02, -0.9, z0], [cl / 2 + 0.03, 0.9, z0 + 3.2], "beam", inst, (0.4, 0.4, 0.4))
    # entablature: architrave, frieze, cornice
    zt = z0 + col_h
    b.box([-L / 2, -W / 2, zt], [L / 2, W / 2, zt + 0.6], mat, inst)
    b.box([-L / 2 - 0.05, -W / 2 - 0.05, zt + 0.6], [L / 2 + 0.05, W / 2 + 0.05, zt + 1.2], mat, inst,
          (0.93, 0.92, 0.9))
    b.box([-L / 2 - 0.2, -W / 2 - 0.2, zt + 1.2], [L / 2 + 0.2, W / 2 + 0.2, zt + 1.4], mat, inst)
    pitch = math.radians(rng.uniform(13, 17))
    gable_roof(b, -L / 2 - 0.1, L / 2 + 0.1, -W / 2 - 0.2, W / 2 + 0.2, zt + 1.4, pitch, 0.3,
               str(rng.choice(["roof_tiles", "slate"])), inst, gable=mat, under=mat)


def build_ruin(b: MeshBuilder, rng: np.random.Generator, inst: int) -> None:
    L, W = rng.uniform(8, 12), rng.uniform(6, 9)
    th = rng.uniform(0.45, 0.6)
    mat = str(rng.choice(["stone", "brick", "limestone"]))
    h_full = rng.uniform(4.5, 7.0)
    walls = [((-L / 2, -W / 2), (L / 2, -W / 2)), ((L / 2, -W / 2), (L / 2, W / 2)),
             ((L / 2, W / 2), (-L / 2, W / 2)), ((-L / 2, W / 2), (-L / 2, -W / 2))]
    # a broken skyline: smooth random profile per wall, jagged steps, a breach or two
    for p, q in walls:
        p, q = np.array(p), np.array(q)
        length = np.linalg.norm(q - p)
        t = (q - p) / length
        nrm = np.array([t[1], -t[0]])
        n_seg = int(length / 0.45)
        edges = np.linspace(0, length, n_seg + 1)
        phase = rng.uniform(0, 6)
        prof = h_full * (0.55 + 0.35 * np.sin(phase + np.linspace(0, rng.uniform(2, 5), n_seg)))
        prof *= rng.uniform(0.8, 1.05, n_seg)
        breach = rng.integers(0, n_seg)
        bw = int(rng.integers(2, 5))
        prof[max(0, breach - bw): breach + bw] = rng.uniform(0.2, 0.9)
        win = int(rng.integers(2, n_seg - 3))
        for i in range(n_seg):
            a, c = edges[i], edges[i + 1]
            hh = prof[i]
            corners = [p + t * a - nrm * th / 2, p + t * c + nrm * th / 2]
            lo = np.minimum(corners[0], corners[1])
            hi = np.maximum(corners[0], corners[1])
            if win <= i < win + 3 and hh > 3.2:  # a window opening: wall below and above the gap
                b.box([lo[0], lo[1], 0], [hi[0], hi[1], 1.2], mat, inst)
                b.box([lo[0], lo[1], 2.6], [hi[0], hi[1], hh], mat, inst)
            else:
                b.box([lo[0], lo[1], 0], [hi[0], hi[1], hh], mat, inst)
        # remnants of plaster on the inside
        for _ in range(3):
            s = rng.uniform(0.5, length - 2)
            z = rng.uniform(0.3, 2.0)
            pa = p + t * s + nrm * (th / 2 + 0.03)
            pb = p + t * (s + rng.uniform(0.8, 1.8)) + nrm * (th / 2 + 0.03)
            b.quad([pa[0], pa[1], z], [pb[0], pb[1], z], [pb[0], pb[1], z + 1.0], [pa[0], pa[1], z + 1.0],
                   "plaster", inst)
    # rubble and a fallen beam inside (part of the annotated ruin)
    for _ in range(int(rng.integers(14, 26))):
        x, y = rng.uniform(-L / 2 + 0.8, L / 2 - 0.8), rng.uniform(-W / 2 + 0.8, W / 2 - 0.8)
        s = rng.uniform(0.2, 0.5)
        b.box([x - s, y - s * 0.7, 0], [x + s, y + s * 0.7, s * rng.uniform(0.6, 1.2)], mat, inst,
              yaw=rng.uniform(0, np.pi))
    b.beam([-L / 3, -W / 4, 0.15], [L / 4, W / 5, 1.4], 0.25, 0.25, "beam", inst)
    b.beam([L / 5, -W / 3, 0.15], [L / 3, W / 4, 0.2], 0.22, 0.22, "beam", inst)

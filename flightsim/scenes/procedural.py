"""The six built-in structures, their ground and clutter. Every dimension, material choice and clutter
position is drawn from the seed, so seeds 0..k train and unseen seeds test."""

from __future__ import annotations

import math

import numpy as np

from flightsim.materials import build_atlas
from flightsim.scenes.builder import MeshBuilder, rot_z
from flightsim.scenes.scene import Scene, SceneObject

TARGET_ID = 1


# --- shared parts ------------------------------------------------------------------------------------------

def gable_roof(b: MeshBuilder, x0: float, x1: float, y0: float, y1: float, z_eave: float, pitch: float,
               overhang: float, material: str, inst: int, gable: str | None = "plaster", thickness: float = 0.18,
               under: str = "beam", tint=(1, 1, 1), gable_tint=(1, 1, 1)) -> float:
    """Gable roof with the ridge along x over the wall rectangle [x0,x1]×[y0,y1]; returns the ridge height."""
    ym = (y0 + y1) / 2
    half = (y1 - y0) / 2
    z_ridge = z_eave + half * math.tan(pitch)
    drop = overhang * math.tan(pitch)
    xa, xb = x0 - overhang, x1 + overhang
    for side in (-1, 1):
        ye = ym + side * (half + overhang)
        top = [[xa, ye, z_eave - drop], [xb, ye, z_eave - drop], [xb, ym, z_ridge], [xa, ym, z_ridge]]
        b.quad(*top, material, inst, tint)
        bot = [[p[0], p[1], p[2] - thickness] for p in top]
        b.quad(*bot, under, inst)
        b.quad(top[0], top[1], bot[1], bot[0], under, inst)  # eave fascia
        for xe in (xa, xb):  # verge boards
            b.quad([xe, ye, z_eave - drop], [xe, ym, z_ridge], [xe, ym, z_ridge - thickness],
                   [xe, ye, z_eave - drop - thickness], under, inst)
    # ridge cap
    b.beam([xa, ym, z_ridge + 0.03], [xb, ym, z_ridge + 0.03], 0.22, 0.12, material, inst, tint)
    if gable:
        for xg in (x0, x1):
            b.add(np.array([[xg, y0, z_eave], [xg, y1, z_eave], [xg, ym, z_ridge]]), np.array([[0, 1, 2]]),
                  gable, inst, gable_tint)
    return z_ridge


def ground(b: MeshBuilder, rng: np.random.Generator, half: float = 300.0) -> None:
    b.quad([-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0], "grass", 0)


def apron(b: MeshBuilder, x0: float, x1: float, y0: float, y1: float, material: str = "gravel") -> None:
    b.quad([x0, y0, 0.02], [x1, y0, 0.02], [x1, y1, 0.02], [x0, y1, 0.02], material, 0)


def tree(b: MeshBuilder, rng: np.random.Generator, x: float, y: float, height: float) -> None:
    trunk_h = height * rng.uniform(0.3, 0.45)
    r = height * rng.uniform(0.025, 0.04)
    b.cylinder((x, y), 0.0, trunk_h + 0.5, r, r * 0.7, 7, "bark", 0, phase=rng.uniform(0, 6))
    green = tuple(rng.uniform(0.75, 1.2, 3) * np.array([0.95, 1.05, 0.9]))
    if rng.random() < 0.4:  # conifer: stacked cones
        n = int(rng.integers(3, 5))
        for i in range(n):
            z0 = trunk_h * 0.6 + i * (height - trunk_h) / (n + 0.5)
            rad = height * 0.22 * (1 - i / (n + 1))
            b.cylinder((x, y), z0, z0 + (height - z0) * 0.7 + 0.5, rad, 0.05, 9, "foliage", 0, green,
                       phase=rng.uniform(0, 6))
    else:
        crown = height - trunk_h
        for _ in range(int(rng.integers(2, 4))):
            c = (x + rng.normal(0, crown * 0.12), y + rng.normal(0, crown * 0.12),
                 trunk_h + crown * rng.uniform(0.4, 0.6))
            rad = crown * rng.uniform(0.35, 0.5)
            b.blob(c, (rad, rad, rad * 0.9), "foliage", rng, 0, green, 0.18, 1)


def rock(b: MeshBuilder, rng: np.random.Generator, x: float, y: float, size: float) -> None:
    b.blob((x, y, size * 0.15), (size, size * rng.uniform(0.6, 1.0), size * rng.uniform(0.4, 0.7)), "rock", rng,
           0, tuple(rng.uniform(0.85, 1.15, 3)), 0.3, 1)


def clutter(b: MeshBuilder, rng: np.random.Generator, footprint: float, r_min: float, r_max: float,
            objects: list[SceneObject], density: float = 1.0, keep_out=None) -> None:
    """Rocks and bushes near the target, trees beyond the viewing shell so teleported cameras never sit inside
    a crown; all unannotated."""

    def polar(r0: float, r1: float) -> tuple[float, float]:
        for _ in range(50):  # rejection sampling against the keep-out area (a river)
            a = rng.uniform(0, 2 * np.pi)
            r = math.sqrt(rng.uniform(r0 * r0, r1 * r1))
            x, y = r * math.cos(a), r * math.sin(a)
            if keep_out is None or not keep_out(x, y):
                break
        return x, y

    def record(kind: str, mark: int) -> None:
        bb = b.bounds_since(mark)
        objects.append(SceneObject(0, None, bb[0], bb[1], kind))

    for _ in range(int(rng.integers(14, 24) * density)):
        x, y = polar(footprint + 1.5, r_max)
        m = b.mark()
        rock(b, rng, x, y, rng.uniform(0.3, 1.3))
        record("rock", m)
    for _ in range(int(rng.integers(5, 10) * density)):
        x, y = polar(footprint + 2.5, max(footprint + 3.0, 0.8 * r_min))
        m = b.mark()
        b.blob((x, y, 0.5), (rng.uniform(0.6, 1.2),) * 2 + (rng.uniform(0.6, 1.0),), "foliage", rng, 0,
               tuple(rng.uniform(0.8, 1.2, 3)), 0.25, 1)
        record("bush", m)
    for _ in range(int(rng.integers(25, 40) * density)):
        x, y = polar(r_max + 4.0, r_max + 60.0)
        m = b.mark()
        tree(b, rng, x, y, rng.uniform(6.0, 14.0))
        record("tree", m)


def _wall_frame(b: MeshBuilder, rng: np.random.Generator, x0: float, x1: float, y: float, z0: float, z1: float,
                nrm_y: float, inst: int, bay: float = 1.3, braces: bool = True) -> list[tuple[float, float]]:
    """Half-timbering on a wall along x at y (facing nrm_y = ±1): posts, rails, braces; returns the bays."""
    n_bays = max(2, round((x1 - x0) / bay))
    xs = np.linspace(x0, x1, n_bays + 1)
    yo = y + nrm_y * 0.04
    nrm = np.array([0.0, nrm_y, 0.0])
    for x in xs:
        b.beam([x, yo, z0], [x, yo, z1], 0.18, 0.1, "beam", inst, normal=nrm)
    zm = z0 + (z1 - z0) * rng.uniform(0.3, 0.4)
    for z in (z0 + 0.09, zm, z1 - 0.09):
        b.beam([x0, yo, z], [x1, yo, z], 0.18, 0.1, "beam", inst, normal=nrm)
    if braces:
        for i in range(n_bays):
            if rng.random() < 0.5:
                a, c = (xs[i], xs[i + 1]) if rng.random() < 0.5 else (xs[i + 1], xs[i])
                b.beam([a, yo, z0 + 0.1], [c, yo, zm], 0.14, 0.1, "beam", inst, normal=nrm)
    return [(xs[i], xs[i + 1]) for i in range(n_bays)]


def _place_target(b: MeshBuilder, mark: int, yaw: float) -> np.ndarray:
    """Rotates the target about the vertical and re-centres it on the origin; returns its bbox."""
    b.transform_since(mark, rot_z(yaw), np.zeros(3))
    bb = b.bounds_since(mark, TARGET_ID)
    shift = -np.array([(bb[0, 0] + bb[1, 0]) / 2, (bb[0, 1] + bb[1, 1]) / 2, 0.0])
    b.transform_since(mark, np.eye(3), shift)
    return b.bounds_since(mark, TARGET_ID)


# --- the structures ----------------------------------------------------------------------------------------
# Each builds around the origin with its long axis along x; _place_target rotates and centres it.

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
        bays = _wall_frame(b, rng, -X, X, s * Y, z1, z2, s, inst)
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
        bays = _wall_frame(b, rng, -Y, Y, 0.0, z1, z2, 1.0, inst, braces=True)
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


def build_bridge(b: MeshBuilder, rng: np.random.Generator, inst: int, river: list | None = None) -> None:
    n = int(rng.integers(2, 4))
    span = rng.uniform(5.0, 7.5)
    pier = rng.uniform(1.4, 2.2)
    W = rng.uniform(4.0, 5.5)
    deck = rng.uniform(5.5, 8.0)
    mat = str(rng.choice(["stone", "limestone", "brick"]))
    spring = rng.uniform(1.2, 2.5)
    rise = min(span / 2 * rng.uniform(0.7, 1.0), deck - spring - 0.8)
    total = n * span + (n - 1) * pier
    x = -total / 2
    for i in range(n):
        b.arch_span(x, x + span, -W / 2, W / 2, spring, deck, rise, mat, inst, segments=18)
        # spring walls below the arch, on the piers/abutments
        x += span
        if i < n - 1:
            b.box([x, -W / 2, 0], [x + pier, W / 2, deck], mat, inst)
            for s in (-1, 1):  # cutwaters
                b.add(np.array([[x, s * W / 2, 0], [x + pier, s * W / 2, 0], [x + pier / 2, s * (W / 2 + pier * 0.6), 0],
                                [x, s * W / 2, spring + 1], [x + pier, s * W / 2, spring + 1],
                                [x + pier / 2, s * (W / 2 + pier * 0.6), spring + 1]]),
                      np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [2, 0, 3], [2, 3, 5], [3, 4, 5]]), mat,
                      inst)
            x += pier
    # fill from ground to spring level under each arch end is the pier; abutments and approach ramps
    ab = rng.uniform(2.0, 3.0)
    ramp = deck * rng.uniform(1.6, 2.2)
    for s in (-1, 1):
        x0 = s * total / 2
        x1 = s * (total / 2 + ab)
        b.box([min(x0, x1), -W / 2 - 0.3, 0], [max(x0, x1), W / 2 + 0.3, deck], mat, inst)
        x2 = s * (total / 2 + ab + ramp)
        prof = np.array([[x1, 0], [x2, 0], [x1, deck]]) if s > 0 else np.array([[x1, 0], [x1, deck], [x2, 0]])
        b.prism(prof, -W / 2 - 0.3, W / 2 + 0.3, "stone", 0)  # the approach embankment is ground, not bridge
    # spandrel-level deck, road and parapets
    b.box([-total / 2 - ab, -W / 2 - 0.15, deck], [total / 2 + ab, W / 2 + 0.15, deck + 0.3], mat, inst,
          (0.9, 0.9, 0.9))
    b.box([-total / 2 - ab, -W / 2 + 0.4, deck + 0.3], [total / 2 + ab, W / 2 - 0.4, deck + 0.36], "gravel", inst)
    for s in (-1, 1):
        y0, y1 = sorted((s * (W / 2 + 0.1), s * (W / 2 - 0.4)))
        b.box([-total / 2 - ab, y0, deck + 0.3], [total / 2 + ab, y1, deck + 1.2], mat, inst)
        b.box([-total / 2 - ab - 0.05, y0 - 0.06, deck + 1.2], [total / 2 + ab + 0.05, y1 + 0.06, deck + 1.32],
              "limestone", inst)
    if river is not None:
        river.append(total if n == 2 else total - 2 * span)


def build_tower(b: MeshBuilder, rng: np.random.Generator, inst: int) -> None:
    H = rng.uniform(18, 28)
    square = rng.random() < 0.6
    s = rng.uniform(4.0, 6.0)
    mat = str(rng.choice(["stone", "brick", "limestone"]))
    plinth = 1.2
    if square:
        b.box([-s / 2 - 0.3, -s / 2 - 0.3, 0], [s / 2 + 0.3, s / 2 + 0.3, plinth], "stone", inst)
        b.box([-s / 2, -s / 2, plinth], [s / 2, s / 2, H], mat, inst)
        for z in np.arange(plinth + 4.0, H - 1, rng.uniform(4.0, 5.5)):  # string courses
            b.box([-s / 2 - 0.12, -s / 2 - 0.12, z], [s / 2 + 0.12, s / 2 + 0.12, z + 0.25], "limestone", inst)
        for side in range(4):
            yaw = side * math.pi / 2
            nrm = np.array([math.cos(yaw), math.sin(yaw), 0.0])
            for z in np.arange(plinth + 2.5, H - 4, 3.5):
                b.window(nrm * s / 2 + [0, 0, z], 0.35, 1.1, yaw, inst, sill=False, frame_material="limestone")
            # belfry: big openings near the top
            b.window(nrm * s / 2 + [0, 0, H - 2.2], s * 0.45, 1.8, yaw, inst, frame_material="limestone")
            if side == 0:
                b.box(nrm * s / 2 + [-0.02, -0.7, plinth], nrm * s / 2 + [0.08, 0.7, plinth + 2.4], "timber", inst)
        roof = rng.random() < 0.5
        if roof:
            b.cylinder((0, 0), H, H + s * rng.uniform(1.2, 2.0), s / 2 * 1.45, 0.05, 4, "slate", inst,
                       phase=math.pi / 4)
        else:
            b.box([-s / 2 - 0.25, -s / 2 - 0.25, H], [s / 2 + 0.25, s / 2 + 0.25, H + 0.3], mat, inst)
            k = max(3, int(s / 0.9))
            for i in range(k):
                for side in range(4):
                    a = -s / 2 - 0.25 + (i + 0.25) * (s + 0.5) / k
                    w = 0.5 * (s + 0.5) / k
                    lo, hi = [a, -s / 2 - 0.25, H + 0.3], [a + w, -s / 2 + 0.2, H + 1.2]
                    m = b.mark()
                    b.box(lo, hi, mat, inst)
                    b.transform_since(m, rot_z(side * math.pi / 2), np.zeros(3))
    else:
        seg = int(rng.choice([8, 12, 16]))
        r = s / 2
        b.cylinder((0, 0), 0, plinth, r + 0.35, r + 0.3, seg, "stone", inst)
        b.cylinder((0, 0), plinth, H, r, r * 0.92, seg, mat, inst)
        for z in np.arange(plinth + 4.0, H - 1, 4.5):
            b.cylinder((0, 0), z, z + 0.25, r * (1 - 0.08 * z / H) + 0.12, None, seg, "limestone", inst)
        for z in np.arange(plinth + 2.5, H - 2, 3.5):
            yaw = rng.uniform(0, 2 * np.pi)
            rr = r * (1 - 0.08 * z / H)
            b.window(np.array([math.cos(yaw), math.sin(yaw), 0]) * rr + [0, 0, z], 0.35, 1.0, yaw, inst, sill=False,
                     frame_material="limestone")
        b.box([r - 0.1, -0.7, plinth], [r + 0.12, 0.7, plinth + 2.4], "timber", inst)
        b.cylinder((0, 0), H, H + 0.4, r * 0.92 + 0.35, None, seg, "limestone", inst)
        b.cylinder((0, 0), H + 0.4, H + 0.4 + s * rng.uniform(1.0, 1.8), r * 0.92 + 0.45, 0.05, seg, "slate", inst)


BUILDERS = {
    "tavern": (build_tavern, "building"), "chalet": (build_chalet, "building"),
    "temple": (build_temple, "building"), "ruin": (build_ruin, "building"),
    "bridge": (build_bridge, "bridge"), "tower": (build_tower, "tower"),
}


def make_scene(name: str, seed: int = 0, clutter_on: bool = True, atlas_seed: int | None = None) -> Scene:
    """``atlas_seed`` picks the texture atlas (default: ``seed``). The atlas draws from its own generator and is
    ~95% of a build, so geometry-only callers pass a fixed one: vertices stay those of ``seed``."""
    build, cls = BUILDERS[name]
    rng = np.random.default_rng([seed, sum(map(ord, name))])
    atlas = build_atlas(seed if atlas_seed is None else atlas_seed)
    mats = {n: i for i, n in enumerate(atlas.names)}
    b = MeshBuilder(mats)
    ground(b, rng)
    m = b.mark()
    river: list = []
    if name == "bridge":
        build_bridge(b, rng, TARGET_ID, river)
    else:
        build(b, rng, TARGET_ID)
    yaw = rng.uniform(0, 2 * np.pi)
    bb = _place_target(b, m, yaw)
    objects = [SceneObject(TARGET_ID, cls, bb[0], bb[1], name)]
    foot = float(np.linalg.norm(bb[1, :2] - bb[0, :2]) / 2)
    keep_out = None
    if river:  # a stream under the bridge, across its axis
        half = river[0] / 2 - 0.3
        R = rot_z(yaw)

        def keep_out(x: float, y: float) -> bool:
            return abs(x * R[0, 0] + y * R[1, 0]) < half + 2.0
        m2 = b.mark()
        b.quad([-half, -120, 0.03], [half, -120, 0.03], [half, 120, 0.03], [-half, 120, 0.03], "water", 0)
        for s in (-1, 1):
            b.quad([s * half, -120, 0.035], [s * (half + 1.5), -120, 0.035], [s * (half + 1.5), 120, 0.035],
                   [s * half, 120, 0.035], "gravel", 0)
        b.transform_since(m2, R, np.zeros(3))
    else:
        apron(b, bb[0, 0] - 1.5, bb[1, 0] + 1.5, bb[0, 1] - 1.5, bb[1, 1] + 1.5,
              str(rng.choice(["gravel", "paving"])) if name != "ruin" else "gravel")
    if clutter_on:
        probe = Scene(name, seed, {"instance": np.zeros(1, np.int32)}, atlas, objects, np.array([0, 0, 1.0]), 0.3)
        r_min, r_max = probe.shell()
        clutter(b, rng, foot, r_min, r_max, objects, keep_out=keep_out)
    arrays = b.finish(np.asarray(atlas.texels_per_metre))
    az, el = rng.uniform(0, 2 * np.pi), math.radians(rng.uniform(30, 65))
    sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return Scene(name=name, seed=seed, arrays=arrays, atlas=atlas, objects=objects, sun_direction=sun,
                 ambient=float(rng.uniform(0.3, 0.42)))

"""Parts every procedural scene shares: ground, apron, trees, rocks, clutter, a gable roof, half-timbering, and
the placement of the target at the origin."""

from __future__ import annotations

import math

import numpy as np

from flightsim.scenes.builder import MeshBuilder, rot_z
from flightsim.scenes.scene import SceneObject

TARGET_ID = 1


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


def wall_frame(b: MeshBuilder, rng: np.random.Generator, x0: float, x1: float, y: float, z0: float, z1: float,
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


def place_target(b: MeshBuilder, mark: int, yaw: float) -> np.ndarray:
    """Rotates the target about the vertical and re-centres it on the origin; returns its bbox."""
    b.transform_since(mark, rot_z(yaw), np.zeros(3))
    bb = b.bounds_since(mark, TARGET_ID)
    shift = -np.array([(bb[0, 0] + bb[1, 0]) / 2, (bb[0, 1] + bb[1, 1]) / 2, 0.0])
    b.transform_since(mark, np.eye(3), shift)
    return b.bounds_since(mark, TARGET_ID)

"""The two infrastructure families: bridge and tower (built around the origin, long axis along x)."""

from __future__ import annotations

import math

import numpy as np

from flightsim.scenes.builder import MeshBuilder, rot_z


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

"""Procedural materials: seeded, tileable colour textures with a mip pyramid, packed in one flat atlas.

Every surface gets texture at the scale SIFT works on (bricks, stone blocks, planks, tiles, weathering
blotches). Tiles are generated once per scene seed; the renderer samples them per hit point with one
gather (``MaterialAtlas.sample``), picking the mip level from distance and slant so far surfaces do not
alias into noise.
"""

from __future__ import annotations

import colorsys
import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

TILE = 512  # texels per tile side (power of two: the mip chain halves it down to 1)

Rgb = tuple[float, float, float]


def periodic_noise(rng: np.random.Generator, size: int = TILE, beta: float = 2.0,
                   stretch: tuple[float, float] = (1.0, 1.0), low_cut: float = 1.0) -> np.ndarray:
    """Tileable fractal noise (zero mean, unit std) by spectral synthesis: FFT noise is periodic by construction,
    which no library noise function here guarantees."""
    fx = np.fft.fftfreq(size)[None, :] * size * stretch[0]
    fy = np.fft.fftfreq(size)[:, None] * size * stretch[1]
    f = np.sqrt(fx * fx + fy * fy)
    amp = np.where(f >= low_cut, 1.0 / np.maximum(f, 1e-9) ** (beta / 2.0), 0.0)
    spec = np.fft.fft2(rng.standard_normal((size, size))) * amp
    n = np.real(np.fft.ifft2(spec))
    n -= n.mean()
    return (n / (n.std() + 1e-12)).astype(np.float32)


def _grid_cells(size: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Cell index and fractional position (0..1) of each texel along one axis for n equal cells."""
    x = (np.arange(size) + 0.5) * n / size
    return np.floor(x).astype(int), x - np.floor(x)


def jitter_colour(rng: np.random.Generator, rgb: Rgb, hue: float = 0.03, sat: float = 0.15, val: float = 0.12) -> Rgb:
    h, s, v = colorsys.rgb_to_hsv(*rgb)
    h = (h + rng.uniform(-hue, hue)) % 1.0
    s = float(np.clip(s * (1 + rng.uniform(-sat, sat)), 0, 1))
    v = float(np.clip(v * (1 + rng.uniform(-val, val)), 0, 1))
    return colorsys.hsv_to_rgb(h, s, v)


def _to_u8(img: np.ndarray) -> np.ndarray:
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _colour_field(base: Rgb, shade: np.ndarray) -> np.ndarray:
    return np.asarray(base, np.float32)[None, None, :] * shade[..., None]


def _weather(rng: np.random.Generator, img: np.ndarray, strength: float = 0.25) -> np.ndarray:
    """Stains and soot: low-frequency blotches that darken (and slightly desaturate) a surface."""
    blot = periodic_noise(rng, img.shape[0], beta=3.0, low_cut=2.0)
    dark = np.clip((blot - 0.6) * strength, 0, 0.45)
    grey = img.mean(axis=2, keepdims=True)
    out = img * (1 - dark[..., None]) + 0.15 * dark[..., None] * (grey - img)
    return out


# --- tile generators: (rng, base colour) -> float RGB tile in [0, 1] --------------------------------------

def brick(rng: np.random.Generator, base: Rgb, mortar: Rgb = (0.72, 0.70, 0.66)) -> np.ndarray:
    rows, cols = 48, 16
    ri, rf = _grid_cells(TILE, rows)
    yy = np.repeat(ri[:, None], TILE, 1)
    x = (np.arange(TILE) + 0.5)[None, :] * cols / TILE + 0.5 * (yy % 2)
    ci = np.floor(x).astype(int) % cols
    cf = x - np.floor(x)
    per = rng.normal(0, 0.13, (rows, cols))
    tone = rng.uniform(-0.06, 0.06, (rows, cols, 3))
    n = periodic_noise(rng, beta=1.2)
    shade = 1 + per[yy, ci] + 0.06 * n
    img = _colour_field(base, shade) + tone[yy, ci]
    joint = (rf[:, None] < 0.12) | (cf < 0.035)
    img[joint] = np.asarray(mortar, np.float32) * (1 + 0.08 * n[joint, None])
    return _weather(rng, img, 0.35)


def stone(rng: np.random.Generator, base: Rgb, rows: int = 14, joint: Rgb = (0.30, 0.29, 0.27)) -> np.ndarray:
    """Irregular ashlar: rows of random heights, blocks of random widths, each with its own tone."""
    img = np.zeros((TILE, TILE, 3), np.float32)
    cut = np.sort(rng.choice(np.arange(8, TILE - 8), rows - 1, replace=False))
    ys = np.concatenate([[0], cut, [TILE]])
    chisel = periodic_noise(rng, beta=1.4)
    big = periodic_noise(rng, beta=2.6)
    jw = 4
    for r in range(rows):
        y0, y1 = ys[r], ys[r + 1]
        h = y1 - y0
        xs = [int(rng.integers(0, TILE))]
        while xs[-1] - xs[0] < TILE - int(1.2 * h):
            xs.append(xs[-1] + int(rng.uniform(1.2, 3.0) * max(h, 16)))
        xs.append(xs[0] + TILE)
        for b in range(len(xs) - 1):
            c = np.asarray(jitter_colour(rng, base, 0.04, 0.3, 0.2), np.float32)
            cols = np.arange(xs[b], xs[b + 1]) % TILE
            img[y0:y1, cols] = c
            img[y0:y1, xs[b] % TILE: xs[b] % TILE + jw] = joint
        img[y0:y0 + jw, :] = joint
    img *= (1 + 0.12 * chisel + 0.12 * big)[..., None]
    return _weather(rng, img, 0.4)


def planks(rng: np.random.Generator, base: Rgb, boards: int = 20, vertical: bool = True) -> np.ndarray:
    grain = periodic_noise(rng, beta=1.8, stretch=(1.0, 0.08) if vertical else (0.08, 1.0))
    fine = periodic_noise(rng, beta=1.0)
    bi, bf = _grid_cells(TILE, boards)
    per = rng.normal(0, 0.12, boards)
    if vertical:
        idx, frac = np.broadcast_to(bi[None, :], (TILE, TILE)), np.broadcast_to(bf[None, :], (TILE, TILE))
    else:
        idx, frac = np.broadcast_to(bi[:, None], (TILE, TILE)), np.broadcast_to(bf[:, None], (TILE, TILE))
    shade = 1 + per[idx] + 0.14 * grain + 0.04 * fine
    shade = np.where((frac < 0.06) | (frac > 0.97), 0.45, shade)
    # knots: a few dark ellipses per tile
    img = _colour_field(base, shade)
    yy, xx = np.mgrid[0:TILE, 0:TILE]
    for _ in range(int(rng.integers(6, 14))):
        cx, cy, r = rng.uniform(0, TILE), rng.uniform(0, TILE), rng.uniform(3, 7)
        dx = (xx - cx + TILE / 2) % TILE - TILE / 2
        dy = (yy - cy + TILE / 2) % TILE - TILE / 2
        k = (dx / r) ** 2 + (dy / (2.2 * r)) ** 2 < 1 if vertical else (dx / (2.2 * r)) ** 2 + (dy / r) ** 2 < 1
        img[k] *= 0.55
    return _weather(rng, img, 0.3)


def beam(rng: np.random.Generator, base: Rgb) -> np.ndarray:
    grain = periodic_noise(rng, beta=1.6, stretch=(0.15, 1.0))
    n = periodic_noise(rng, beta=2.2)
    img = _colour_field(base, 1 + 0.18 * grain + 0.1 * n)
    return _weather(rng, img, 0.3)


def tiles(rng: np.random.Generator, base: Rgb, rows: int = 26, cols: int = 22, moss: float = 0.3) -> np.ndarray:
    ri, rf = _grid_cells(TILE, rows)
    yy = np.repeat(ri[:, None], TILE, 1)
    x = (np.arange(TILE) + 0.5)[None, :] * cols / TILE + 0.5 * (yy % 2)
    ci = np.floor(x).astype(int) % cols
    cf = x - np.floor(x)
    per = rng.normal(0, 0.16, (rows, cols))
    odd = rng.random((rows, cols)) < 0.06  # replaced tiles: clearly lighter or darker than their neighbours
    per[odd] += rng.choice([-0.35, 0.3], odd.sum())
    n = periodic_noise(rng, beta=1.3)
    # tile bodies bulge: bright in the middle of each tile, dark where the next row overlaps it
    shade = (1 + per[yy, ci]) * (0.7 + 0.35 * np.sin(np.pi * cf) ** 0.5) * (1.05 - 0.45 * rf[:, None] ** 3)
    img = _colour_field(base, shade + 0.05 * n)
    m = periodic_noise(rng, beta=2.8, low_cut=2.0)
    mm = np.clip(m - 0.8, 0, 1) * moss
    img = img * (1 - mm[..., None]) + mm[..., None] * np.array([0.32, 0.38, 0.18], np.float32)
    return _weather(rng, img, 0.3)


def plaster(rng: np.random.Generator, base: Rgb) -> np.ndarray:
    n1 = periodic_noise(rng, beta=2.4)
    n2 = periodic_noise(rng, beta=1.0)
    img = _colour_field(base, 1 + 0.07 * n1 + 0.05 * n2)
    # flaked patches show the stone/brick underneath
    f = periodic_noise(rng, beta=2.6, low_cut=2.0)
    patch = f > 1.6
    img[patch] = img[patch] * np.array([0.72, 0.6, 0.5], np.float32)
    spots = periodic_noise(rng, beta=0.4) > 2.6
    img[spots] *= 0.8
    return _weather(rng, img, 0.45)


def glass(rng: np.random.Generator, base: Rgb, frame: Rgb = (0.9, 0.88, 0.82), panes: tuple[int, int] = (2, 3)
          ) -> np.ndarray:
    """One window per tile (UVs of window faces start at the window's corner): panes, muntins, reflections."""
    yy, xx = np.mgrid[0:TILE, 0:TILE] / TILE
    refl = periodic_noise(rng, beta=2.8) * 0.25 + 0.6 * (1 - yy) + 0.3 * np.clip(np.sin((xx + yy) * 7.0), 0, 1)
    img = _colour_field(base, 0.6 + 0.5 * refl)
    px, py = panes
    edge = 0.07
    mx = (np.abs(((xx * px + 0.5) % 1) - 0.5) < 0.02 * px) | (xx < edge) | (xx > 1 - edge)
    my = (np.abs(((yy * py + 0.5) % 1) - 0.5) < 0.02 * py) | (yy < edge) | (yy > 1 - edge)
    img[mx | my] = frame
    return img


def marble(rng: np.random.Generator, base: Rgb) -> np.ndarray:
    n = periodic_noise(rng, beta=2.2)
    veins = np.exp(-np.abs(periodic_noise(rng, beta=2.4)) * 6.0)
    fine = periodic_noise(rng, beta=0.8)
    img = _colour_field(base, 1 + 0.06 * n - 0.28 * veins + 0.04 * fine)
    return _weather(rng, img, 0.5)


def _discs(rng: np.random.Generator, img: np.ndarray, n: int, rmin: float, rmax: float, colours: np.ndarray,
           squash: float = 0.8) -> np.ndarray:
    """Scatters n shaded elliptical blobs (stones, tufts) with wrap-around, so the tile stays periodic."""
    size = img.shape[0]
    for _ in range(n):
        r = rng.uniform(rmin, rmax)
        cx, cy = rng.uniform(0, size, 2)
        x0, y0 = int(cx - r - 1), int(cy - r - 1)
        k = int(2 * r + 3)
        yy, xx = np.mgrid[y0:y0 + k, x0:x0 + k]
        q = ((xx - cx) / r) ** 2 + ((yy - cy) / (r * squash)) ** 2
        m = q < 1
        c = colours[rng.integers(len(colours))] * rng.uniform(0.8, 1.2)
        shade = (1.1 - 0.5 * np.clip((yy - cy) / (r * squash), -1, 1))[..., None]  # lit from above, dark below
        img[yy[m] % size, xx[m] % size] = (c * shade)[m]
    return img


def ground(rng: np.random.Generator, base: Rgb, dry: Rgb = (0.55, 0.48, 0.30)) -> np.ndarray:
    n_big = periodic_noise(rng, beta=2.6)
    n_mid = periodic_noise(rng, beta=1.6)
    blades = periodic_noise(rng, beta=0.3)
    mix = np.clip(0.5 + 0.45 * n_big, 0, 1)[..., None]
    img = (np.asarray(base, np.float32) * (1 - mix) + np.asarray(dry, np.float32) * mix)
    # tufts: band-limited blobs a few decimetres across, darker and greener than the sward around them
    tuft = periodic_noise(rng, beta=2.0, low_cut=12.0)
    img = img * (1 + 0.16 * n_mid + 0.10 * blades + 0.35 * np.tanh(1.5 * tuft))[..., None]
    soil = periodic_noise(rng, beta=2.2, low_cut=6.0) > 1.5
    img[soil] = img[soil] * 0.35 + np.array([0.40, 0.32, 0.22], np.float32) * 0.65
    # patches a few decimetres across (bare soil, dark clumps, pale dry grass): blobs that survive at distance
    _discs(rng, img, 160, 5.0, 14.0, np.array([[0.36, 0.29, 0.20], [0.16, 0.24, 0.08], [0.62, 0.58, 0.36]]), 0.9)
    _discs(rng, img, 420, 1.5, 4.5, np.array([[0.62, 0.60, 0.56], [0.45, 0.42, 0.38], [0.70, 0.66, 0.58]]))
    _discs(rng, img, 140, 1.0, 2.0, np.array([[0.95, 0.92, 0.75], [0.85, 0.75, 0.30], [0.80, 0.50, 0.60]]), 1.0)
    return img


def gravel(rng: np.random.Generator, base: Rgb) -> np.ndarray:
    n = periodic_noise(rng, beta=0.6)
    m = periodic_noise(rng, beta=2.0)
    img = _colour_field(base, 1 + 0.22 * n + 0.12 * m)
    b = np.asarray(base, np.float32)
    return _discs(rng, img, 1100, 2.0, 7.0, np.array([b * 1.3, b * 0.75, b * 1.05, b * 0.55]))


def foliage(rng: np.random.Generator, base: Rgb) -> np.ndarray:
    n = periodic_noise(rng, beta=1.1)
    m = periodic_noise(rng, beta=2.4)
    shade = np.where(n < -0.9, 0.35, 1 + 0.25 * n) * (1 + 0.15 * m)
    return _colour_field(base, shade)


def bark(rng: np.random.Generator, base: Rgb) -> np.ndarray:
    n = periodic_noise(rng, beta=1.5, stretch=(1.0, 0.2))
    return _colour_field(base, 1 + 0.3 * n)


def rock(rng: np.random.Generator, base: Rgb) -> np.ndarray:
    n = periodic_noise(rng, beta=1.9)
    f = periodic_noise(rng, beta=0.8)
    cracks = np.exp(-np.abs(periodic_noise(rng, beta=2.0)) * 9)
    img = _colour_field(base, 1 + 0.2 * n + 0.08 * f - 0.35 * cracks)
    lichen = periodic_noise(rng, beta=2.5) > 1.4
    img[lichen] = img[lichen] * np.array([0.95, 1.0, 0.7], np.float32)
    return img


def water(rng: np.random.Generator, base: Rgb) -> np.ndarray:
    n = periodic_noise(rng, beta=1.5, stretch=(0.3, 1.0))
    sky = periodic_noise(rng, beta=2.6)
    img = _colour_field(base, 1 + 0.3 * n + 0.25 * sky)
    glint = periodic_noise(rng, beta=1.0, stretch=(0.25, 1.0)) > 2.2  # sun glints and foam on ripple crests
    img[glint] = (0.75, 0.82, 0.85)
    return img


@dataclass(frozen=True)
class MaterialSpec:
    name: str
    make: Callable[[np.random.Generator, Rgb], np.ndarray]
    base: Rgb
    texels_per_metre: float


# name → generator, base colour (jittered per seed) and scale; texture scale chosen so the pattern's features
# (bricks, blocks, boards, tiles) have their real size.
SPECS: tuple[MaterialSpec, ...] = (
    MaterialSpec("grass", ground, (0.30, 0.42, 0.18), 24.0),
    MaterialSpec("gravel", gravel, (0.55, 0.52, 0.47), 48.0),
    MaterialSpec("plaster", plaster, (0.86, 0.80, 0.68), 48.0),
    MaterialSpec("brick", brick, (0.62, 0.30, 0.22), 128.0),
    MaterialSpec("stone", stone, (0.58, 0.55, 0.50), 48.0),
    MaterialSpec("timber", planks, (0.52, 0.36, 0.22), 96.0),
    MaterialSpec("beam", beam, (0.30, 0.20, 0.13), 128.0),
    MaterialSpec("roof_tiles", tiles, (0.62, 0.27, 0.18), 64.0),
    MaterialSpec("shingles", lambda r, b: tiles(r, b, rows=40, cols=36, moss=0.5), (0.42, 0.36, 0.30), 96.0),
    MaterialSpec("slate", lambda r, b: tiles(r, b, rows=24, cols=16, moss=0.15), (0.34, 0.36, 0.40), 64.0),
    MaterialSpec("glass", glass, (0.25, 0.33, 0.42), 1.0),  # window faces carry their own [0,1]·TILE UVs
    MaterialSpec("marble", marble, (0.86, 0.83, 0.76), 48.0),
    MaterialSpec("limestone", lambda r, b: stone(r, b, rows=8), (0.78, 0.74, 0.64), 40.0),
    MaterialSpec("foliage", foliage, (0.22, 0.36, 0.14), 96.0),
    MaterialSpec("bark", bark, (0.36, 0.27, 0.20), 128.0),
    MaterialSpec("rock", rock, (0.52, 0.50, 0.47), 64.0),
    MaterialSpec("water", water, (0.18, 0.30, 0.34), 24.0),
    MaterialSpec("paint", lambda r, b: beam(r, b), (0.20, 0.35, 0.22), 128.0),  # shutters, doors
    MaterialSpec("concrete", lambda r, b: gravel(r, b), (0.62, 0.61, 0.58), 64.0),
    MaterialSpec("paving", lambda r, b: stone(r, b, rows=22, joint=(0.25, 0.24, 0.22)), (0.62, 0.58, 0.52), 36.0),
)
MATERIAL_NAMES: tuple[str, ...] = tuple(s.name for s in SPECS)


@dataclass
class MaterialAtlas:
    """All tiles and their mip levels flattened into one (N, 3) uint8 array, so a frame samples with one gather."""

    names: list[str] = field(default_factory=list)
    texels_per_metre: list[float] = field(default_factory=list)
    mean_colour: list[np.ndarray] = field(default_factory=list)
    _chunks: list[np.ndarray] = field(default_factory=list)
    _offsets: list[list[int]] = field(default_factory=list)
    _log2size: list[int] = field(default_factory=list)
    _size: int = 0
    _flat: np.ndarray | None = None
    _tables: tuple | None = None

    LEVELS = 10  # mip levels kept per tile (512 → 1)

    def add(self, name: str, tile: np.ndarray, texels_per_metre: float) -> int:
        """Adds an RGB uint8 tile (resized to a power-of-two square) and its mip chain; returns its material id."""
        t = np.ascontiguousarray(tile[..., :3]).astype(np.uint8)
        side = 1 << int(np.clip(round(np.log2(max(t.shape[:2]))), 0, 11))
        if t.shape[0] != side or t.shape[1] != side:
            t = cv2.resize(t, (side, side), interpolation=cv2.INTER_AREA)
        offs, lvl = [], t
        for _ in range(self.LEVELS):
            offs.append(self._size)
            self._chunks.append(lvl.reshape(-1, 3))
            self._size += lvl.shape[0] * lvl.shape[1]
            if lvl.shape[0] > 1:
                lvl = cv2.resize(lvl, (lvl.shape[1] // 2, lvl.shape[0] // 2), interpolation=cv2.INTER_AREA)
        self.names.append(name)
        self.texels_per_metre.append(float(texels_per_metre))
        self.mean_colour.append(t.reshape(-1, 3).mean(axis=0) / 255.0)
        self._offsets.append(offs)
        self._log2size.append(int(np.log2(side)))
        self._flat = None
        self._tables = None
        return len(self.names) - 1

    def id(self, name: str) -> int:
        return self.names.index(name)

    def tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(flat texels (N,3) uint8, offsets (M, LEVELS) int64, log2 side (M,) int64)."""
        if self._flat is None:
            self._flat = np.concatenate(self._chunks, axis=0)
        return self._flat, np.asarray(self._offsets, np.int64), np.asarray(self._log2size, np.int64)

    def sample(self, mat: np.ndarray, u: np.ndarray, v: np.ndarray, level: np.ndarray) -> np.ndarray:
        """Nearest-texel lookup with wrap-around: texel coordinates (u, v) are in level-0 units."""
        flat, offs, l2 = self.tables()
        l2m = l2[mat]
        lvl = np.minimum(level, l2m)
        side_log = l2m - lvl
        mask = np.left_shift(1, side_log) - 1
        # floor, not truncation: UVs go negative on the far side of a primitive's origin
        ui = np.right_shift(np.floor(u).astype(np.int32), lvl) & mask
        vi = np.right_shift(np.floor(v).astype(np.int32), lvl) & mask
        return flat[offs[mat, lvl] + (vi << side_log) + ui]


@functools.lru_cache(maxsize=8)
def build_atlas(seed: int) -> MaterialAtlas:
    """Every built-in material, colours and patterns drawn from ``seed`` (so scene variants look different)."""
    atlas = MaterialAtlas()
    root = np.random.default_rng([seed, 7919])
    for spec in SPECS:
        rng = np.random.default_rng([seed, abs(hash_name(spec.name))])
        base = jitter_colour(root, spec.base)
        atlas.add(spec.name, _to_u8(spec.make(rng, base)), spec.texels_per_metre)
    return atlas


def hash_name(name: str) -> int:
    """Stable across runs (Python's hash() of str is salted per process)."""
    return int.from_bytes(name.encode()[:8].ljust(8, b"\0"), "little") % (2**31)

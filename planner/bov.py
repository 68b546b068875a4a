"""Bag-of-Views (thesis §2.3.3, Algorithm 1; reward eq. 4.23–4.25).

The target's appearance is held as regional visual vocabularies, one per range of viewpoints
(``id = azimuth // (2π/N)``, optionally × elevation bins). Each range keeps a bounded *reservoir* of the
descriptors it accepted (Algorithm R: a uniform sample of everything accepted, at most
``max_descriptors_per_range``) and a codebook of ``words`` K-means centres, re-clustered after every accepted
view, warm-started from the previous codebook, so a view's cost does not grow with the mission's length.

Similarity is cosine. Descriptors are L2-normalised before clustering (spherical K-means: on unit vectors the
Euclidean assignment equals the cosine assignment) and codebook words are stored unit-norm. Binary descriptors
(ORB, AKAZE, BRISK) are unpacked to ±1 float vectors, so their cosine is ``1 − 2·Hamming/bits``.

Defined edge cases: an empty, black or featureless image has no descriptors, utility 0, and is rejected (forced
updates accept it but change nothing; reward −1). A range whose vocabulary is empty treats every descriptor as
dissimilar (max cos = 0), so the first view with any feature is always kept. A viewpoint at the target centre
(r ≈ 0) or with a non-finite angle raises ``ValueError``.
"""

from __future__ import annotations

import json
import math
import struct
import time
from dataclasses import dataclass

import cv2
import numpy as np

from conventions.camera import Viewpoint

EXTRACTORS: dict[str, int] = {"sift": 128, "orb": 256, "akaze": 488, "brisk": 512, "kaze": 64}
_BINARY = {"orb", "akaze", "brisk"}
_MAGIC = b"UAVBOV1\n"
_KMEANS_MAX_ITER = 10  # warm-started: the codebook moves little per view, and this bounds the cost


@dataclass
class BoVUpdate:
    accepted: bool
    utility: float
    reward: float
    range_id: int
    n_features: int
    ms: float


def _make_extractor(name: str, max_features: int):
    if name == "sift":
        return cv2.SIFT_create(nfeatures=max_features)
    if name == "orb":
        return cv2.ORB_create(nfeatures=max_features)
    if name == "akaze":
        return cv2.AKAZE_create()
    if name == "brisk":
        return cv2.BRISK_create()
    if name == "kaze":
        return cv2.KAZE_create()
    raise ValueError(f"unknown extractor {name!r}; known: {', '.join(EXTRACTORS)}")


def _normalise(x: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(x, axis=1, keepdims=True)
    return (x / np.maximum(n, 1e-12)).astype(np.float32)


def _max_cos(desc: np.ndarray, codebook: np.ndarray) -> np.ndarray:
    """Per row of ``desc`` (unit rows), the cosine to its nearest word; 0 against an empty codebook."""
    if len(desc) == 0:
        return np.zeros(0, dtype=np.float32)
    if len(codebook) == 0:
        return np.zeros(len(desc), dtype=np.float32)
    return np.clip((desc @ codebook.T).max(axis=1), -1.0, 1.0)


class _Range:
    __slots__ = ("held", "seen", "views", "codebook")

    def __init__(self, dim: int):
        self.held = np.zeros((0, dim), dtype=np.float32)
        self.seen = 0  # descriptors ever accepted into this range (the reservoir's stream length)
        self.views = 0  # views accepted into this range
        self.codebook = np.zeros((0, dim), dtype=np.float32)


class BagOfViews:
    def __init__(
        self,
        n_ranges: int = 8,
        words: int = 50,
        extractor: str = "sift",
        elevation_bins: int = 1,
        max_descriptors_per_range: int = 4000,
        seed: int = 0,
        max_features: int = 1000,
        max_elevation: float = math.pi / 2,
        centre_descriptors: bool = False,
    ):
        if n_ranges < 1 or elevation_bins < 1:
            raise ValueError("n_ranges and elevation_bins must be ≥ 1")
        if words < 1:
            raise ValueError("words must be ≥ 1")
        if max_descriptors_per_range < words:
            raise ValueError("max_descriptors_per_range must be ≥ words")
        if extractor not in EXTRACTORS:
            raise ValueError(f"unknown extractor {extractor!r}; known: {', '.join(EXTRACTORS)}")
        self.n_ranges = int(n_ranges)
        self.words = int(words)
        self.extractor = extractor
        self.elevation_bins = int(elevation_bins)
        self.max_descriptors_per_range = int(max_descriptors_per_range)
        self.seed = int(seed)
        self.max_features = int(max_features)
        self.max_elevation = float(max_elevation)
        self.centre_descriptors = bool(centre_descriptors)
        self.dim = EXTRACTORS[extractor]
        self._rng = np.random.Generator(np.random.PCG64(self.seed))
        self._ranges = [_Range(self.dim) for _ in range(self.n_ranges * self.elevation_bins)]
        self._detector = _make_extractor(extractor, self.max_features)
        import sklearn.cluster  # noqa: F401 - import once here (~1 s), not inside the first update's timing

    # ---- geometry -------------------------------------------------------------------------------------------
    @property
    def n_vocabularies(self) -> int:
        return len(self._ranges)

    def range_id(self, viewpoint: Viewpoint) -> int:
        r, az, el = float(viewpoint.r), float(viewpoint.azimuth), float(viewpoint.elevation)
        if not (math.isfinite(r) and math.isfinite(az) and math.isfinite(el)):
            raise ValueError(f"viewpoint has a non-finite component: {viewpoint}")
        if r <= 1e-6:
            raise ValueError("viewpoint is at the target centre (r ≈ 0): it has no viewing direction")
        az = az % (2.0 * math.pi)
        # the epsilon puts views placed exactly on a range boundary (az = 2πk/N) in range k despite rounding
        a = min(int(math.floor(az / (2.0 * math.pi / self.n_ranges) + 1e-9)), self.n_ranges - 1)
        if self.elevation_bins == 1:
            return a
        frac = min(max(el / self.max_elevation, 0.0), 1.0)
        e = min(int(frac * self.elevation_bins), self.elevation_bins - 1)
        return e * self.n_ranges + a

    # ---- features -------------------------------------------------------------------------------------------
    def features(self, image: np.ndarray | None) -> np.ndarray:
        """Unit-norm descriptors (N×D float32) of ``image`` (RGB/gray uint8, or float in [0, 1]); N may be 0."""
        empty = np.zeros((0, self.dim), dtype=np.float32)
        if image is None:
            return empty
        img = np.asarray(image)
        if img.size == 0 or img.ndim not in (2, 3):
            return empty
        if img.dtype != np.uint8:
            f = np.nan_to_num(img.astype(np.float64))
            img = np.clip(f * 255.0 if f.max(initial=0.0) <= 1.0 else f, 0, 255).astype(np.uint8)
        if img.ndim == 3:
            img = cv2.cvtColor(img[..., :3], cv2.COLOR_RGB2GRAY) if img.shape[2] >= 3 else img[..., 0]
        img = np.ascontiguousarray(img)
        if min(img.shape) < 16 or int(img.max()) == int(img.min()):
            return empty  # too small or constant (e.g. black): no detector finds anything
        _, desc = self._detector.detectAndCompute(img, None)
        if desc is None or len(desc) == 0:
            return empty
        if self.extractor in _BINARY:
            bits = np.unpackbits(desc.astype(np.uint8), axis=1)[:, : self.dim]
            desc = bits.astype(np.float32) * 2.0 - 1.0
        desc = desc.astype(np.float32)
        if self.centre_descriptors:
            # SIFT is non-negative, so raw cosines of unrelated patches sit near 0.5–0.8; centring each
            # descriptor turns cosine into Pearson correlation, which is ≈ 0 for unrelated patches
            desc = desc - desc.mean(axis=1, keepdims=True)
        return _normalise(desc)

    # ---- Algorithm 1 ----------------------------------------------------------------------------------------
    def _dissim(self, desc: np.ndarray, rid: int) -> np.ndarray:
        return (1.0 - _max_cos(desc, self._ranges[rid].codebook)).astype(np.float32)

    def dissimilarity(self, image: np.ndarray, viewpoint: Viewpoint) -> np.ndarray:
        """Per-descriptor ``1 − max cos`` against the codebook of the view's range (for Fig. 4.5-style plots)."""
        return self._dissim(self.features(image), self.range_id(viewpoint))

    @staticmethod
    def _utility_of(desc: np.ndarray, codebook: np.ndarray) -> float:
        return float(np.sum(1.0 - 2.0 * _max_cos(desc, codebook), dtype=np.float64))

    def utility(self, image: np.ndarray, viewpoint: Viewpoint) -> float:
        """Algorithm 1, lines 6–9: Σ over the view's descriptors of (1 − 2·max cos to the range's words)."""
        rid = self.range_id(viewpoint)
        return self._utility_of(self.features(image), self._ranges[rid].codebook)

    def update(self, image: np.ndarray, viewpoint: Viewpoint, force: bool = False) -> BoVUpdate:
        """Algorithm 1 accept/reject (utility > 0, or ``force``); an accepted view's descriptors join its range and
        the range is re-clustered. reward = eq. 4.23: dist(ν_after, ν_before) − 1 over that range."""
        t0 = time.perf_counter()
        u = self.update_descriptors(self.features(image), viewpoint, force)
        u.ms = (time.perf_counter() - t0) * 1e3
        return u

    def update_descriptors(self, desc: np.ndarray, viewpoint: Viewpoint, force: bool = False) -> BoVUpdate:
        """:meth:`update` for descriptors already extracted by :meth:`features` (``ms`` excludes extraction)."""
        t0 = time.perf_counter()
        rid = self.range_id(viewpoint)
        desc = np.asarray(desc, dtype=np.float32).reshape(-1, self.dim)
        rng_ = self._ranges[rid]
        util = self._utility_of(desc, rng_.codebook)
        accepted = bool(force or util > 0.0)
        reward = -1.0
        if accepted and len(desc):
            before = rng_.codebook
            self._add(rng_, desc)
            self._recluster(rng_)
            reward = self.vocabulary_change(rng_.codebook, before) - 1.0
        if accepted:
            rng_.views += 1
        return BoVUpdate(accepted=accepted, utility=util, reward=float(reward), range_id=rid,
                         n_features=int(len(desc)), ms=(time.perf_counter() - t0) * 1e3)

    @staticmethod
    def vocabulary_change(after: np.ndarray, before: np.ndarray) -> float:
        """eq. 4.24: Σ over the words of ``after`` of (1 − cos to the nearest word of ``before``); the thesis's
        'argmin cos' means the nearest word, i.e. the largest cosine. An empty ``before`` counts 1 per word."""
        return float(np.sum(1.0 - _max_cos(after, before), dtype=np.float64))

    def _add(self, r: _Range, desc: np.ndarray) -> None:
        """Reservoir sampling (Algorithm R) bounds the descriptors a range holds."""
        cap = self.max_descriptors_per_range
        free = max(0, min(cap - len(r.held), len(desc)))
        if free:
            r.held = np.concatenate([r.held, desc[:free]], axis=0)
        rest = desc[free:]
        if len(rest):
            stream_pos = r.seen + free + np.arange(len(rest))  # 0-based index of each item in the stream
            j = np.floor(self._rng.random(len(rest)) * (stream_pos + 1)).astype(np.int64)
            keep = j < cap
            slots, src = j[keep], np.nonzero(keep)[0]
            if len(slots):
                # a later item wins a slot drawn twice, as in the sequential algorithm
                _, last = np.unique(slots[::-1], return_index=True)
                idx = len(slots) - 1 - last
                r.held[slots[idx]] = rest[src[idx]]
        r.seen += len(desc)

    def _recluster(self, r: _Range) -> None:
        from sklearn.cluster import KMeans
        from threadpoolctl import threadpool_limits

        if len(r.held) <= self.words:
            r.codebook = r.held.copy()
            return
        k = self.words
        init = r.codebook
        if len(init) < k:
            # grow the codebook with held descriptors farthest from it (k-means++-like, deterministic)
            fill = r.held[np.argsort(_max_cos(r.held, init), kind="stable")[: k - len(init)]]
            init = np.concatenate([init, fill], axis=0) if len(init) else fill
        km = KMeans(n_clusters=k, init=init.astype(np.float32), n_init=1, max_iter=_KMEANS_MAX_ITER,
                    random_state=int(self._rng.integers(2**31 - 1)))
        # one thread: sklearn's own OpenMP team kept spinning after each fit and took the cores from the
        # service's perception network (a frame 117 → 177 ms); a 50-word fit gains little from a second core
        with threadpool_limits(limits=1, user_api="openmp"):
            km.fit(r.held)
        r.codebook = _normalise(km.cluster_centers_)

    # ---- summaries ------------------------------------------------------------------------------------------
    def range_utilities(self) -> list[float]:
        """Per range, the fill of its descriptor reservoir in [0, 1] (0 = never seen, 1 = at capacity)."""
        return [len(r.held) / self.max_descriptors_per_range for r in self._ranges]

    def range_stats(self) -> list[dict]:
        return [{"range_id": i, "views": r.views, "descriptors_seen": r.seen, "descriptors_held": len(r.held),
                 "words": len(r.codebook)} for i, r in enumerate(self._ranges)]

    def codebook(self, range_id: int) -> np.ndarray:
        return self._ranges[range_id].codebook.copy()

    # ---- persistence ----------------------------------------------------------------------------------------
    def _config(self) -> dict:
        return {"n_ranges": self.n_ranges, "words": self.words, "extractor": self.extractor,
                "elevation_bins": self.elevation_bins, "max_descriptors_per_range": self.max_descriptors_per_range,
                "seed": self.seed, "max_features": self.max_features, "max_elevation": self.max_elevation,
                "centre_descriptors": self.centre_descriptors}

    def to_bytes(self) -> bytes:
        """The whole state (config, RNG, reservoirs, codebooks) as bytes; deterministic for a given state."""
        header = {"config": self._config(), "rng": self._rng.bit_generator.state,
                  "ranges": [{"seen": r.seen, "views": r.views, "held": len(r.held), "words": len(r.codebook)}
                             for r in self._ranges]}
        hb = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
        parts = [_MAGIC, struct.pack("<Q", len(hb)), hb]
        for r in self._ranges:
            parts.append(np.ascontiguousarray(r.held, dtype="<f4").tobytes())
            parts.append(np.ascontiguousarray(r.codebook, dtype="<f4").tobytes())
        return b"".join(parts)

    @classmethod
    def from_bytes(cls, b: bytes) -> BagOfViews:
        if not b.startswith(_MAGIC):
            raise ValueError("not a serialised BagOfViews (bad magic)")
        off = len(_MAGIC)
        (n,) = struct.unpack_from("<Q", b, off)
        off += 8
        header = json.loads(b[off: off + n].decode())
        off += n
        bov = cls(**header["config"])
        bov._rng.bit_generator.state = header["rng"]
        if len(header["ranges"]) != len(bov._ranges):
            raise ValueError("serialised BagOfViews has an inconsistent number of ranges")
        for r, meta in zip(bov._ranges, header["ranges"], strict=True):
            for attr, count in (("held", meta["held"]), ("codebook", meta["words"])):
                size = count * bov.dim * 4
                if off + size > len(b):
                    raise ValueError("serialised BagOfViews is truncated")
                arr = np.frombuffer(b, dtype="<f4", count=count * bov.dim, offset=off).reshape(count, bov.dim)
                setattr(r, attr, arr.astype(np.float32))
                off += size
            r.seen, r.views = int(meta["seen"]), int(meta["views"])
        if off != len(b):
            raise ValueError("serialised BagOfViews has trailing bytes")
        return bov

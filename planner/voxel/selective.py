"""Selective sampling (thesis §2.3.2): views sorted by their single-view SAE IoU (the utility-ordered set) are
admitted one by one, best first, while their ORB feature matches with every view already admitted stay below
a threshold, until ``k`` are admitted.

Reading: "the number of matching features between the view in question and the existing views" is taken per
admitted view (the view must be distinct from each of them: max over the set < threshold). A match is an ORB
descriptor pair that passes Lowe's ratio test on BFMatcher(Hamming) 2-NN. If fewer than ``k`` views qualify,
the set is filled with the best remaining views in utility order (flagged ``filled``), so the VAE always gets
its ``k`` inputs.

ORB needs a 31-px patch plus border, more than a 32×32 thumbnail has, so views are upsampled ×``UPSCALE``
(bilinear) before detection.

Admission also needs at least ``min_keypoints`` ORB keypoints in the candidate. "Few matches" is evidence that a
view shows a different side only if the view has features that could have matched; a near-featureless view
(an extra-zoomed close-up of a flat patch) matches nothing and would otherwise pass the test unconditionally.
The floor is calibrated on training objects (``calibrate_min_keypoints``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

UPSCALE = 4
RATIO = 0.75
DEFAULT_THRESHOLD = 12
DEFAULT_MIN_KEYPOINTS = 0  # no floor unless one is calibrated and passed in


def orb_descriptors(view: np.ndarray, n_features: int = 200) -> np.ndarray | None:
    """ORB descriptors (M, 32) uint8 of one grey view (uint8 or float in [0, 1]); None when none are found."""
    img = np.asarray(view)
    if img.dtype != np.uint8:
        img = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    big = cv2.resize(img, None, fx=UPSCALE, fy=UPSCALE, interpolation=cv2.INTER_LINEAR)
    orb = cv2.ORB_create(nfeatures=n_features, edgeThreshold=15, patchSize=15, fastThreshold=10)
    _, des = orb.detectAndCompute(big, None)
    return des


def count_matches(des_a: np.ndarray | None, des_b: np.ndarray | None, ratio: float = RATIO) -> int:
    """Number of ratio-test ORB matches between two descriptor sets (0 if either is empty)."""
    if des_a is None or des_b is None or len(des_a) < 2 or len(des_b) < 2:
        return 0
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(des_a, des_b, k=2)
    return sum(1 for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance)


def keypoint_count(des: np.ndarray | None) -> int:
    """Number of ORB keypoints behind a descriptor set (0 for None)."""
    return 0 if des is None else len(des)


@dataclass
class Selection:
    indices: list[int]  # chosen views, in admission order
    admitted: int  # how many passed the ORB test (the rest, if any, are utility-ordered fill)
    max_matches: list[int]  # per chosen view, its largest match count with the views admitted before it
    featureless: int = 0  # candidates refused for having fewer than ``min_keypoints`` keypoints

    @property
    def filled(self) -> bool:
        return self.admitted < len(self.indices)


def selective_sample(views: np.ndarray, utilities: np.ndarray, k: int = 10,
                     threshold: int = DEFAULT_THRESHOLD, descriptors: list | None = None,
                     min_keypoints: int = DEFAULT_MIN_KEYPOINTS) -> Selection:
    """Pick ``k`` of ``views`` (V, H, W): utility-ordered, each admitted view having at least
    ``min_keypoints`` ORB keypoints and < ``threshold`` ORB matches with every previously admitted one;
    fill from utility order if fewer qualify."""
    n = len(views)
    if k > n:
        raise ValueError(f"cannot pick {k} views out of {n}")
    des = descriptors if descriptors is not None else [orb_descriptors(v) for v in views]
    order = [int(i) for i in np.argsort(-np.asarray(utilities, float), kind="stable")]
    chosen: list[int] = []
    worst: list[int] = []
    featureless = 0
    for i in order:
        if len(chosen) == k:
            break
        if keypoint_count(des[i]) < min_keypoints:
            featureless += 1
            continue
        m = max((count_matches(des[i], des[j]) for j in chosen), default=0)
        if m < threshold:
            chosen.append(i)
            worst.append(m)
    admitted = len(chosen)
    for i in order:
        if len(chosen) == k:
            break
        if i not in chosen:
            chosen.append(i)
            worst.append(max((count_matches(des[i], des[j]) for j in chosen[:admitted]), default=0))
    return Selection(chosen, admitted, worst, featureless)


def random_sample(n: int, k: int, rng: np.random.Generator) -> list[int]:
    return [int(i) for i in rng.choice(n, k, replace=False)]


def pair_match_counts(view_sets: list[np.ndarray], azimuths: list[np.ndarray], outliers: list[np.ndarray],
                      same_side: float = np.radians(30.0), distinct: float = np.radians(90.0),
                      pairs_per_set: int = 40, seed: int = 0) -> tuple[list[int], list[int]]:
    """ORB match counts of random pairs of ordinary views of one object: (pairs < ``same_side`` apart in
    azimuth, pairs > ``distinct`` apart). How far apart the two lists lie is how much the test can tell."""
    rng = np.random.default_rng(seed)
    same, other = [], []
    for views, az, out in zip(view_sets, azimuths, outliers, strict=True):
        des = [orb_descriptors(v) for v in views]
        for _ in range(pairs_per_set):
            a, b = rng.choice(len(views), 2, replace=False)
            if out[a] or out[b]:
                continue
            d = abs((az[a] - az[b] + np.pi) % (2 * np.pi) - np.pi)
            if d < same_side:
                same.append(count_matches(des[a], des[b]))
            elif d > distinct:
                other.append(count_matches(des[a], des[b]))
    return same, other


def calibrate_threshold(view_sets: list[np.ndarray], azimuths: list[np.ndarray], outliers: list[np.ndarray],
                        distinct: float = np.radians(90.0), false_reject: float = 0.05, pairs_per_set: int = 40,
                        seed: int = 0) -> int:
    """A threshold from training objects only: the smallest match count that at most ``false_reject`` of the
    pairs of ordinary views showing *different sides* of one object (more than ``distinct`` apart in azimuth)
    reach. A candidate admitted while its matches stay below it is then refused for resembling an admitted
    view in at most 5 % of the cases where it really shows another side (§2.3.2: "images … referring to
    different sides of the target").

    Why this operating point: on 32×32 thumbnails the ORB match count separates views < 30° apart from views
    > 90° apart only weakly (ROC AUC ≈ 0.65 on training pairs; medians 13 vs 10 matches), so a threshold near
    the same-side median — the first rule, 13 — refused about a third of all distinct views and replaced
    high-utility views with low-utility ones. A weak test has to be run at a low false-rejection rate.
    (An even earlier rule, the median over all view pairs, gave 8.)
    """
    _, counts = pair_match_counts(view_sets, azimuths, outliers, distinct=distinct, pairs_per_set=pairs_per_set,
                                  seed=seed)
    if not counts:
        return DEFAULT_THRESHOLD
    c = np.sort(np.asarray(counts))
    # smallest t with share(counts >= t) <= false_reject
    for t in range(int(c[0]), int(c[-1]) + 2):
        if np.mean(c >= t) <= false_reject:
            return max(1, t)
    return int(c[-1]) + 1


def calibrate_min_keypoints(view_sets: list[np.ndarray], outliers: list[np.ndarray],
                            quantile: float = 0.10) -> int:
    """A keypoint floor from training objects only: the ``quantile`` of the ORB keypoint counts of their
    ordinary (not extra-zoomed) views, so that 90% of ordinary views can be admitted; views with less texture
    than that carry too few features for "few matches" to mean "a different side"."""
    counts = [keypoint_count(orb_descriptors(v)) for views, out in zip(view_sets, outliers, strict=True)
              for v, o in zip(views, out, strict=True) if not o]
    if not counts:
        return DEFAULT_MIN_KEYPOINTS
    return int(np.floor(np.quantile(counts, quantile)))

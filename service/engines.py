"""The one place the service reaches into perception and planner. Everything here is a call into those
packages; imports are lazy so `uavscan --help` and the API stay light until a mission needs them."""

from __future__ import annotations

import collections
import json
import logging
import os
import queue
import threading
from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np

from conventions.camera import Intrinsics, Viewpoint
from service.records import Budget, Target

log = logging.getLogger(__name__)

BOV_OPTIONS = {"n_ranges": 8, "words": 50, "extractor": "sift"}


def available_planners() -> list[str]:
    """The planners a mission may fly (planner.base.PLANNER_NAMES)."""
    from planner.base import PLANNER_NAMES

    return list(PLANNER_NAMES)


# The measured winner goes first (docs/planner.md, `uavscan bench planner`): the model-based nbv planner over
# structure_scan (the paired AUC interval excludes 0), structure_scan over sac.
DEFAULT_ORDER = ("nbv", "structure_scan", "sac", "orbit")


def default_planner() -> str:
    names = available_planners()
    for best in DEFAULT_ORDER:
        if best in names:
            return best
    return names[0]


def check_planner(name: str) -> None:
    names = available_planners()
    if name not in names:
        raise ValueError(f"unknown planner {name!r}; available: {', '.join(names)}")


def make_context(target: Target, intr: Intrinsics, budget: Budget, start: np.ndarray | None,
                 envelope: str = "thesis", standoff_m: float | None = None):
    """The mission's planning context in its envelope (conventions.envelope: ``inspection``, down to the
    mission's standoff from the target's bounds, or ``thesis``, the shell the policy was trained in) and with its
    budget, which the context then referees for the planner, the frame pipeline and the safety gate alike."""
    import dataclasses

    from conventions.envelope import envelope as envelope_of
    from planner.base import PlanContext

    env = envelope_of(envelope)
    if env.mode == "inspection" and standoff_m is not None:
        env = dataclasses.replace(env, standoff_m=float(standoff_m))
    return PlanContext.from_bbox(target.bbox, intr, center=target.center, envelope=env,
                                 budget_views=int(budget.max_views), max_path_m=float(budget.max_path_m),
                                 start_position=start)


def new_planner(name: str, ctx, seed: int, gsd_m: float | None = None):
    """The mission's planner; the model-based one covers at the mission's ground sampling distance."""
    from planner.base import make_planner

    return make_planner(name, ctx, seed, **({"gsd_m": gsd_m} if name == "nbv" and gsd_m else {}))


def planner_from_state(b: bytes):
    from planner.base import Planner

    return Planner.from_state(b)


def new_bov(seed: int):
    from planner.bov import BagOfViews

    return BagOfViews(seed=seed, **BOV_OPTIONS)


def bov_from_bytes(b: bytes):
    from planner.bov import BagOfViews

    return BagOfViews.from_bytes(b)


def observation(rgb: np.ndarray, depth: np.ndarray | None, pose: np.ndarray, vp: Viewpoint, bov_update):
    from planner.base import Observation

    return Observation(rgb=rgb, depth=depth, pose=pose, viewpoint=vp, bov=bov_update)


# ---- wire format --------------------------------------------------------------------------------------------
def decode_frame(rgb_bytes: bytes, depth_bytes: bytes | None, meta: dict):
    """conventions.wire's decoder (the format the vehicle posts); raises ValueError naming the field."""
    from conventions.wire import decode_frame as dec

    return dec(rgb_bytes, depth_bytes, meta)


def decode_npy_depth(b: bytes) -> np.ndarray:
    import io

    try:
        a = np.load(io.BytesIO(b), allow_pickle=False)
    except Exception as e:  # numpy raises several types for a malformed file
        raise ValueError(f"sparse_depth: not a readable .npy array ({e})") from e
    if a.ndim != 2 or not np.issubdtype(a.dtype, np.number):
        raise ValueError("sparse_depth: .npy must be a 2-D numeric array in metres")
    return np.nan_to_num(a.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)


# ---- perception ---------------------------------------------------------------------------------------------
@dataclass
class Perceived:
    depth: np.ndarray  # completed depth (m)
    variance: np.ndarray | None
    boxes: list[list[float]]
    labels: list[str]
    scores: list[float]
    method: str


def limit_blas_threads() -> None:
    """numpy's BLAS on one thread for the whole process: its idle pool threads spin, and on 2 cores they took
    the perception network's cores (a frame 104 → 190–280 ms); the service's matrix work is small."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


def take_batch(q: queue.Queue, first: tuple, max_batch: int) -> tuple[list, list]:
    """``first`` and what is already waiting in ``q`` with the same image size and detect flag, up to
    ``max_batch`` (a batch never waits for frames); ``later``: the others and a stop mark (None), to requeue."""
    batch, later = [first], []
    while len(batch) < max_batch:
        try:
            nxt = q.get_nowait()
        except queue.Empty:
            break
        if nxt is None:
            later.append(nxt)
            break
        same = nxt[1].shape == first[1].shape and nxt[4] == first[4]
        (batch if same else later).append(nxt)
    return batch, later


class PerceptionEngine:
    """Network perception when perception.infer and its weights exist (mode auto or network), else classical
    completion (IP-Basic) with no detections. Shared by all missions. Every network call runs on one
    dedicated thread: each thread that enters torch gets its own OpenMP team, and on 2 cores two teams
    spinning against each other made a frame 40–70 % slower (104 ms on one thread, 160–230 ms from the
    mission pool). Frames that queue up while the network is busy go through it as one batch (up to
    ``max_batch``), which costs less per frame than one at a time. The classical path runs concurrently in the
    callers' threads. ``mc_samples`` > 1 adds the MC-dropout depth variance."""

    def __init__(self, mode: str = "auto", threads: int = 2, mc_samples: int = 4, weights=None,
                 config: str = "default", max_batch: int = 4):
        self.mode = mode
        # torch's thread count is process-wide and the pipeline's other workers need cores too
        self.threads = max(1, min(threads, os.cpu_count() or 1))
        self.mc_samples = mc_samples
        self.max_batch = max(1, int(max_batch))
        self.weights, self.config = weights, config
        self._net = None
        self._queue: queue.Queue = queue.Queue()
        self._worker: threading.Thread | None = None
        self.batches: collections.Counter = collections.Counter()  # batch size → count, for logs and tests
        self.method = "classical"
        if mode in ("auto", "network"):
            # the network is built on the thread that runs it: built on another, every frame was 30 % slower
            loaded: Future = Future()
            self._worker = threading.Thread(target=self._serve, args=(loaded,), name="perception", daemon=True)
            self._worker.start()
            self._net = loaded.result()
            if self._net is None:
                self._worker = None
            else:
                self.method = "network"
        if mode == "network" and self._net is None:
            raise RuntimeError("perception=network but perception.infer.Perceptor is unavailable")

    def _load(self):
        try:
            from perception.infer import Perceptor

            return Perceptor(self.weights, config=self.config, threads=self.threads, mc_samples=self.mc_samples, runtime=os.environ.get("UAVSCAN_PERCEPTION_RUNTIME") or None)  # torch|onnx (None: perception.infer.DEFAULT_RUNTIME)
        except Exception as e:  # missing weights or torch trouble: classical completion still serves
            log.warning("network perception unavailable (%s); using classical completion", e)
            return None

    def perceive(self, rgb: np.ndarray, sparse: np.ndarray | None, intr: Intrinsics,
                 detect: bool = True) -> Perceived:
        """Blocks the calling thread until its frame has been through the network (or classical completion);
        a ValueError names what is wrong with this frame's input. ``detect=False`` skips the detector (a
        mission frame needs only depth; ~15 % of the network's time)."""
        if sparse is None:
            sparse = np.zeros((intr.height, intr.width), np.float32)
        if self._net is None:
            return Perceived(_classical(sparse), None, [], [], [], "classical")
        if self._worker is None:
            raise RuntimeError("the perception engine is closed")
        fut: Future = Future()
        self._queue.put((rgb, sparse, intr, fut, bool(detect)))
        p = fut.result()
        from conventions.frames import CLASS_NAMES

        labels = [CLASS_NAMES[int(x)] if 0 <= int(x) < len(CLASS_NAMES) else str(int(x)) for x in p.labels]
        return Perceived(np.asarray(p.depth, np.float32), p.variance, [list(map(float, b)) for b in p.boxes],
                         labels, [float(s) for s in p.scores], "network")

    def close(self) -> None:
        """Stops the network thread once the frames already queued are done (the service's shutdown)."""
        if self._worker is not None:
            if self.batches:
                log.info("perception batches (size: count): %s", dict(sorted(self.batches.items())))
            self._queue.put(None)
            self._worker.join(timeout=30)
            self._worker = None

    def _serve(self, loaded: Future) -> None:
        net = self._load()
        loaded.set_result(net)
        if net is None:
            return
        while True:
            item = self._queue.get()
            if item is None:
                return
            batch, later = take_batch(self._queue, item, self.max_batch)
            self._run_batch(batch)
            for it in later:  # another image size or detect flag (or the stop mark): a later round
                self._queue.put(it)

    def _run_batch(self, batch: list) -> None:
        self.batches[len(batch)] += 1
        try:
            preds = self._net.predict_batch([(it[0], it[1], it[2]) for it in batch], detect=batch[0][4])
        except BaseException as e:
            if len(batch) == 1:
                batch[0][3].set_exception(e)
                return
            for it in batch:  # one frame's bad input must not fail the others: run them one by one
                self._run_batch([it])
            return
        for it, p in zip(batch, preds, strict=True):
            it[3].set_result(p)


def _classical(sparse: np.ndarray) -> np.ndarray:
    # perception.baselines, not perception.infer: that imports torch, seconds of start-up the classical path
    # does not need (the wire decoder and decode_npy_depth already guarantee finite, non-negative metres)
    from perception.baselines import complete

    return np.asarray(complete(sparse, method="ipbasic"), np.float32)


def dumps(o) -> str:
    return json.dumps(o, allow_nan=False)

"""Perception on a Ray cluster: ``UAVSCAN_PERCEPTION=ray://HOST:PORT`` (Ray Client) or ``ray:ADDRESS`` (a GCS
address, ``ray:auto`` on a cluster node) runs the perception network as N Ray actors instead of in the
service's process; in-process perception stays the default.

The actors are named (``uavscan-perception-<i>`` in the ``uavscan`` namespace) and detached, so every
service replica on the cluster shares the same N: frames from all missions of all replicas queue for them.
Each replica keeps one dispatcher thread: whenever an actor is free it sends it everything that has queued
meanwhile (up to ``max_batch`` frames of one image size), the batching the in-process engine does on one
thread, now across N actors at once. Every actor builds and runs its network on its own thread (the
engine's rule on torch's thread teams) with ``threads`` torch threads, and reserves one CPU of the cluster.
Every Ray node needs this project installed (the same version): the actors import ``perception``."""

from __future__ import annotations

import collections
import logging
import os
import queue
import threading
from concurrent.futures import Future

import numpy as np

from conventions.camera import Intrinsics
from service.engines import Perceived, PerceptionEngine, take_batch

log = logging.getLogger(__name__)
NAMESPACE = "uavscan"


def ray_address(perception: str) -> str | None:
    """The Ray address in a perception setting, None for in-process perception (auto, network, classical)."""
    if perception.startswith("ray://"):
        return perception
    if perception.startswith("ray:"):
        return perception[len("ray:"):] or "auto"
    return None


class PerceptionActor:
    """One perception replica: the in-process engine (network when its weights load, else classical) in a Ray
    worker. Ray runs a synchronous actor's methods one at a time on one thread."""

    def __init__(self, mode: str, threads: int, mc_samples: int, weights, config: str):
        self.engine = PerceptionEngine(mode, threads, mc_samples, weights, config, max_batch=64)
        self.frames = 0

    def info(self) -> dict:
        return {"method": self.engine.method, "mc_samples": self.engine.mc_samples, "pid": os.getpid(),
                "frames": self.frames, "batches": dict(self.engine.batches)}

    def perceive_batch(self, items: list, detect: bool) -> list:
        """Perceived (or the exception, for that frame only) per (rgb, sparse, intrinsics dict) item."""
        self.frames += len(items)
        out: list = [None] * len(items)
        # concurrent callers: the engine's network thread takes them as one batch
        pool = [threading.Thread(target=self._one, args=(it, detect, out, i)) for i, it in enumerate(items)]
        for t in pool:
            t.start()
        for t in pool:
            t.join()
        return out

    def _one(self, it, detect: bool, out: list, i: int) -> None:
        rgb, sparse, intr = it
        try:
            out[i] = self.engine.perceive(rgb, sparse, Intrinsics.from_dict(intr), detect=detect)
        except Exception as e:  # noqa: BLE001 - returned to the poster of this frame
            out[i] = e


class RayPerceptionEngine:
    """The PerceptionEngine interface (``perceive``, ``close``, ``method``, ``mc_samples``, ``batches``) over
    N Ray actors."""

    def __init__(self, address: str, replicas: int = 2, mode: str = "auto", threads: int = 1,
                 mc_samples: int = 4, weights=None, config: str = "default", max_batch: int = 8):
        import ray

        if not ray.is_initialized():
            ray.init(address=address, namespace=NAMESPACE, log_to_driver=False, ignore_reinit_error=True)
        self._ray = ray
        self.address, self.max_batch = address, max(1, int(max_batch))
        # one CPU reserved per actor whatever its torch threads: a reservation of 2 on a 2-CPU head left the
        # second actor unscheduled forever
        actor = ray.remote(num_cpus=1, max_restarts=3, max_task_retries=1)(PerceptionActor)
        self.actors = [actor.options(name=f"uavscan-perception-{i}", namespace=NAMESPACE, lifetime="detached",
                                     get_if_exists=True).remote(mode, threads, mc_samples,
                                                                str(weights) if weights else None, config)
                       for i in range(max(1, int(replicas)))]
        infos = ray.get([a.info.remote() for a in self.actors], timeout=600)
        self.method, self.mc_samples = infos[0]["method"], infos[0]["mc_samples"]
        self.pids = [i["pid"] for i in infos]
        self.batches: collections.Counter = collections.Counter()
        self.per_actor: collections.Counter = collections.Counter()
        self._queue: queue.Queue = queue.Queue()
        self._free: queue.Queue = queue.Queue()
        for i in range(len(self.actors)):
            self._free.put(i)
        self._thread = threading.Thread(target=self._dispatch, name="perception-ray", daemon=True)
        self._thread.start()
        log.info("perception on Ray at %s: %d actors (%s, pids %s)", address, len(self.actors), self.method,
                 self.pids)

    def perceive(self, rgb: np.ndarray, sparse: np.ndarray | None, intr: Intrinsics,
                 detect: bool = True) -> Perceived:
        if self._thread is None:
            raise RuntimeError("the perception engine is closed")
        if sparse is None:
            sparse = np.zeros((intr.height, intr.width), np.float32)
        fut: Future = Future()
        self._queue.put((rgb, sparse, intr, fut, bool(detect)))
        return fut.result()

    def _dispatch(self) -> None:
        while True:
            idx = self._free.get()  # an actor is free: everything queued meanwhile is its batch
            item = self._queue.get()
            if item is None:
                return
            batch, later = take_batch(self._queue, item, self.max_batch)
            for it in later:
                self._queue.put(it)
            self.batches[len(batch)] += 1
            self.per_actor[idx] += len(batch)
            ref = self.actors[idx].perceive_batch.remote([(b[0], b[1], b[2].to_dict()) for b in batch], item[4])
            ref.future().add_done_callback(lambda f, batch=batch, idx=idx: self._done(f, batch, idx))

    def _done(self, f: Future, batch: list, idx: int) -> None:
        self._free.put(idx)
        try:
            results = f.result()
        except BaseException as e:  # the actor died or the cluster is away: these frames fail (500, retried)
            for it in batch:
                it[3].set_exception(e)
            return
        for it, r in zip(batch, results, strict=True):
            if isinstance(r, BaseException):
                it[3].set_exception(r)
            else:
                it[3].set_result(r)

    def stats(self) -> dict:
        """What each actor has done (from the actors themselves): frames and its network's batch sizes."""
        return {"actors": self._ray.get([a.info.remote() for a in self.actors], timeout=60),
                "dispatched_batches": dict(self.batches), "frames_per_actor": dict(self.per_actor)}

    def close(self) -> None:
        """Stops dispatching and disconnects; the detached actors stay for the other replicas (``kill_actors``)."""
        if self._thread is not None:
            self._queue.put(None)
            self._free.put(-1)
            self._thread.join(timeout=30)
            self._thread = None
        if self.batches:
            log.info("ray perception batches (size: count): %s; frames per actor %s",
                     dict(sorted(self.batches.items())), dict(self.per_actor))

    def kill_actors(self) -> None:
        for a in self.actors:
            self._ray.kill(a)


def make_perception(settings) -> PerceptionEngine | RayPerceptionEngine:
    """The service's perception from its settings: in-process (auto, network, classical) or on Ray."""
    address = ray_address(settings.perception)
    if address is None:
        return PerceptionEngine(settings.perception, settings.perception_threads, settings.perception_mc_samples,
                                settings.perception_weights, settings.perception_config)
    return RayPerceptionEngine(address, settings.perception_replicas, settings.perception_ray_mode,
                               settings.perception_threads, settings.perception_mc_samples,
                               settings.perception_weights, settings.perception_config)

"""`uavscan bench NAME --set ray=ADDRESS`: the benchmark's scene/seed pool runs as Ray tasks on a cluster.

The benchmarks spread their independent work (a scene × seed each) with ``concurrent.futures``'
``ProcessPoolExecutor``; while one runs on Ray, that name resolves to ``RayExecutor``, which submits each call
as a Ray task (one CPU) and hands back an ordinary future. The benchmark's code, its per-scene functions and
its JSON are the same as in the local run; every Ray node needs this project installed. The process-pool
initialiser (pinning a local worker to a core) is not run: Ray places the tasks. ``ray_tasks`` in the result
says how many calls went to the cluster (0: that benchmark ran everything in its own process)."""

from __future__ import annotations

import concurrent.futures
import contextlib
from collections.abc import Iterator


def _call(fn, args: tuple, kwargs: dict):
    return fn(*args, **kwargs)


class RayExecutor(concurrent.futures.Executor):
    """A ProcessPoolExecutor look-alike whose calls are Ray tasks; ``max_workers`` is ignored (the cluster's
    CPUs bound the parallelism)."""

    submitted = 0

    def __init__(self, max_workers: int | None = None, mp_context=None, initializer=None, initargs=(), **_kw):
        import ray

        self._task = ray.remote(num_cpus=1, max_retries=1)(_call)

    def submit(self, fn, /, *args, **kwargs) -> concurrent.futures.Future:
        RayExecutor.submitted += 1
        return self._task.remote(fn, args, kwargs).future()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        pass


@contextlib.contextmanager
def on_ray(address: str) -> Iterator[dict]:
    """Connects to the cluster at ``address`` (``ray://HOST:PORT``, ``HOST:PORT``, ``auto``) and routes the
    benchmarks' process pools to it; yields a dict that gets ``ray_tasks``."""
    import ray

    ray.init(address=address, namespace="uavscan", log_to_driver=False, ignore_reinit_error=True)
    saved = concurrent.futures.ProcessPoolExecutor
    RayExecutor.submitted = 0
    info: dict = {}
    concurrent.futures.ProcessPoolExecutor = RayExecutor  # type: ignore[misc]
    try:
        yield info
    finally:
        concurrent.futures.ProcessPoolExecutor = saved  # type: ignore[misc]
        info["ray_tasks"] = RayExecutor.submitted
        ray.shutdown()

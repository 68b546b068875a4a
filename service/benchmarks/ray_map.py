"""`uavscan bench NAME --set ray=ADDRESS`: the benchmark's scene/seed pool runs as Ray tasks on a cluster.

The benchmarks spread their independent work (a scene × seed each) with ``concurrent.futures``'
``ProcessPoolExecutor``; while one runs on Ray, that name resolves to ``RayExecutor``, which submits each call
as a Ray task (one CPU unless the benchmark asks for more through :func:`process_pool`) and hands back an
ordinary future. The benchmark's code, its per-scene functions and its JSON are the same as in the local run;
every Ray node needs this project installed, and paths handed to the tasks must be absolute and on storage
every node sees. The process-pool initialiser (pinning a local worker to a core) is not run: Ray places the
tasks. ``ray_tasks`` in the result says how many calls went to the cluster (0: that benchmark ran everything
in its own process)."""

from __future__ import annotations

import concurrent.futures
import contextlib
from collections.abc import Iterator


def _call(fn, args: tuple, kwargs: dict):
    return fn(*args, **kwargs)


class RayExecutor(concurrent.futures.Executor):
    """A ProcessPoolExecutor look-alike whose calls are Ray tasks reserving ``num_cpus`` each; ``max_workers``
    is ignored (the cluster's CPUs bound the parallelism)."""

    submitted = 0

    def __init__(self, max_workers: int | None = None, mp_context=None, initializer=None, initargs=(), *,
                 num_cpus: float = 1.0, **_kw):
        import ray

        self._task = ray.remote(num_cpus=num_cpus, max_retries=1)(_call)

    def submit(self, fn, /, *args, **kwargs) -> concurrent.futures.Future:
        RayExecutor.submitted += 1
        return self._task.remote(fn, args, kwargs).future()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        pass


def process_pool(max_workers: int, ray_cpus: float = 1.0) -> concurrent.futures.Executor:
    """The benchmark's process pool: ``max_workers`` local processes, or, while :func:`on_ray` routes the
    pools to a cluster, Ray tasks reserving ``ray_cpus`` CPUs each (work that keeps several cores busy, such
    as a mission's service, vehicle and renderer, would otherwise be packed one per CPU)."""
    if concurrent.futures.ProcessPoolExecutor is RayExecutor:
        return RayExecutor(num_cpus=ray_cpus)
    return concurrent.futures.ProcessPoolExecutor(max_workers=max_workers)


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

"""planner.threads: the BLAS cap holds in a process that loaded numpy first and in one that did not."""
import json
import os
import subprocess
import sys

import pytest

CHECK = ("import json, threadpoolctl; print(json.dumps([i['num_threads'] for i in threadpoolctl.threadpool_info()"
         " if i['user_api'] == 'blas']))")


@pytest.mark.parametrize("numpy_first", [True, False])
def test_one_blas_thread(numpy_first: bool) -> None:
    pre = "import numpy; " if numpy_first else ""
    code = f"{pre}from planner.threads import one_blas_thread; one_blas_thread(); import numpy; {CHECK}"
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    counts = json.loads(out.stdout.strip().splitlines()[-1])
    assert counts and all(n == 1 for n in counts)


def test_user_setting_wins() -> None:
    code = f"from planner.threads import one_blas_thread; one_blas_thread(); import numpy; {CHECK}"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [min(2, os.cpu_count() or 1)]  # OpenBLAS caps at the cores

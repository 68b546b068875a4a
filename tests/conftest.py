import os
import sys
from pathlib import Path

# Tests share 2 cores with each other (xdist); keep each worker's math libraries single-threaded.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

# tests/helpers.py (free ports, the CLI as a subprocess) is importable from every test package, whatever the
# import mode
_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)

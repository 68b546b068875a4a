import os

# Tests share 2 cores with each other (xdist); keep each worker's math libraries single-threaded.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

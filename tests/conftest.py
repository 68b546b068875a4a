import logging
import os
import sys
from pathlib import Path

import pytest

# Tests share 2 cores with each other (xdist); keep each worker's math libraries single-threaded.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

# tests/helpers.py (free ports, the CLI as a subprocess) is importable from every test package, whatever the
# import mode
_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)


@pytest.fixture(autouse=True)
def _logging_left_as_found():
    """Logging is process state: a command run in-process (typer's CliRunner) configures it as `uavscan` does
    (service.logging_setup: levels, a handler on the stream of that moment), and no later test may inherit it.
    Only what such a configuration changes is put back; pytest's own capture handlers are its business."""
    loggers = logging.Logger.manager.loggerDict
    root = logging.getLogger()
    saved = {n: (lg.level, lg.propagate, list(lg.handlers)) for n, lg in list(loggers.items())
             if isinstance(lg, logging.Logger)}
    root_level, root_handlers = root.level, list(root.handlers)
    yield
    for h in list(root.handlers):
        if getattr(h, "_uavscan_handler", False) and h not in root_handlers:
            root.removeHandler(h)
    root.setLevel(root_level)
    for n, lg in list(loggers.items()):
        if not isinstance(lg, logging.Logger):
            continue
        level, propagate, handlers = saved.get(n, (logging.NOTSET, True, []))
        lg.setLevel(level)
        lg.propagate = propagate
        for h in list(lg.handlers):
            if h not in handlers:
                lg.removeHandler(h)

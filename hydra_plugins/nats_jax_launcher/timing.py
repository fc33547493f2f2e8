"""Where a sweep's time goes, for `nats-bench --study`: the stage clocks the sweeper and
the launcher both add to (a module of its own, so that neither imports the other for it).

STUDY holds the seconds this process spent in each stage of its sweeps: compose (cells'
configs), check (validation and planning), compile (the launcher compiling or waiting
for a compile; compile_threads: the compile threads' seconds, summed), run
(simulation), jobs (each cell's job: writing its files, .hydra included), cells (how
many), and `first` the clock (perf_counter) when the first batch was checked.
"""

import contextlib
import time
from collections import defaultdict

# Hydra's plugin scan executes every module of the hydra_plugins namespace again, into
# the module objects already imported: the clocks must survive that, since the launcher
# and the sweeper hold the dict they imported first.
if "STUDY" not in globals():
    STUDY: dict[str, float] = defaultdict(float)


@contextlib.contextmanager
def timed(stage: str):
    """Adds the block's wall seconds to STUDY[stage] and this thread's CPU seconds to
    STUDY[stage + "_cpu"] (what a loaded machine does not inflate)."""
    t0, c0 = time.perf_counter(), time.thread_time()
    try:
        yield
    finally:
        STUDY[stage] += time.perf_counter() - t0
        STUDY[stage + "_cpu"] += time.thread_time() - c0

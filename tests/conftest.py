import os
import tempfile

import torch

# Offline wandb everywhere in the tests, whatever the user's environment says.
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")

# The library's caches (reference evaluations, compiled graphs) in a folder of the
# test session's own, never the user's.
os.environ["TORCHRL_IL_CACHE"] = tempfile.mkdtemp(prefix="torchrl_il-test-cache-")

# Under pytest-xdist each worker gets one thread: two workers with two OpenMP
# threads each on two cores spin against each other and run many times slower.
if os.environ.get("PYTEST_XDIST_WORKER"):
    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import os

# Offline wandb everywhere in the tests, whatever the user's environment says.
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")

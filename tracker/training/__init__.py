"""BOBBY2 training, export and quantisation (PyTorch; never imported by the runtime).

Everything torch-dependent lives here. `cli` (the `train` subcommand) and `export` (the `export`
subcommand) import torch only inside `run()`, so `tu3-follow --help` works on a Pi without torch.
"""


class TrainingError(Exception):
    """Bad training input: a missing or malformed dataset, checkpoint or configuration."""

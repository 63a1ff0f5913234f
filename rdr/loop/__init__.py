"""The training loop and how a run shows its progress."""

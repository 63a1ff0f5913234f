"""The run directory and what a resume reads: records, attempts, digests, buffer, checkpoints."""

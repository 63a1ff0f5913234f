"""launcher=slurm with a watchdog (slurm_launcher.py)."""

"""A run's parts, checked and built from its config: validation, build, devices, loading a run back."""

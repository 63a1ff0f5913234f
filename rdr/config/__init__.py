"""The configuration: the schema Hydra checks, the run identity, sweep grids, the reference rates."""

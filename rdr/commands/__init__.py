"""The entry points: launch, dry run, sweep progress, Hydra's config and errors, the renderer."""

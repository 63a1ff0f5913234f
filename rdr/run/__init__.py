"""A run's lifecycle around the loop: claim, skip, resume or refuse, and record how it ended."""

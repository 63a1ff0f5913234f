"""What the loop records or reports beside training: trajectories, trackers, every actor's score."""

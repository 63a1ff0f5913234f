"""How the platform words what it prints, and the optional extras each message names."""

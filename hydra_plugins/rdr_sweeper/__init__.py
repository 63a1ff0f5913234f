"""The union-of-grids sweeper (see union_sweeper.py)."""

"""Tables, figures and summaries of run directories (``python -m analysis``; see docs/analysis.md).

runs.py loads run directories, grids.py holds the paper's grids and names, stats.py the statistics,
tables.py / figures.py / aggregate.py / summary.py build the outputs, paper.py the published numbers,
cli.py the command line.
"""

"""Throughput and scaling measurements (not tests): see docs/performance.md for how to run them."""

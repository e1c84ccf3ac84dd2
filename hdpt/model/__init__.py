"""Physics of each component, as numba-compiled pure functions over SI parameter tuples.

Nothing here knows about YAML, MCAP or the command line.
"""

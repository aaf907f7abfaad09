"""Utilities with no knowledge of trajectories: atomic writes, YAML with line numbers, a parallel
map over a local process pool or a Dask cluster, and attitude conversions (layer 0)."""

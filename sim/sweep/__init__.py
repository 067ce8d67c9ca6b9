"""Robustness sweeps (issue 13): many study runs over a sweep file's axes, on Dask.

``spec`` (the sweep file's schema and its expansion into runs, pure), ``runs`` (one run from its
axis values, reduced to metrics; batches for the workers), ``store`` (Parquet rows as they
arrive, resume), ``cluster`` (a local or remote Dask cluster), ``report`` (tables and heatmaps),
``cli`` (``python -m sim sweep`` and ``sweep-report``); docs/sweeps.md.
"""

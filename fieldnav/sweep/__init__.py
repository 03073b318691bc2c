"""Campaign sweeps: many simulated ``explore`` sessions (sites x parameter sets x seeds) run as
Dask tasks, resumed after a crash, and summarised across seeds with medians and 95% intervals.

Layer: above ``trial`` (a point runs the trial loop and the analysis), below ``app``."""

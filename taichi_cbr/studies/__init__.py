"""Studies made of many virtual tests: the shared tasks, executors (local pool, Dask),
sweeps, calibration, diagnosis, and the report page of an output folder (report)."""

"""Studies made of many virtual tests: the shared tasks, executors (local pool, Dask),
sweeps and calibration."""

"""Files: checkpoints, exports for ParaView and pandas, off-screen rendering, atomic
writes, progress display and the run folder a command owns."""

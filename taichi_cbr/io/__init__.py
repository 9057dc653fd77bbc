"""Files: checkpoints, exports for ParaView and pandas, off-screen rendering, atomic
writes and progress display."""

"""The virtual laboratory, one module per stage of the test: gradation and particle counts,
placement, specimen forming, surcharge and penetration, the CBR arithmetic, lab recordings and
their facts, the mould's walls, micro-parameters and their registry, the cost estimate of a run
and the whole virtual test (the stress servo of a wall is the engine's, engine/servo.py)."""

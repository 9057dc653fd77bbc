"""The virtual laboratory, one module per stage of the test: gradation and particle counts,
placement, specimen forming, surcharge and penetration, the host-side servo, the CBR
arithmetic, lab recordings, the mould's walls, micro-parameters and the whole virtual test."""

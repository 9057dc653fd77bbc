"""The base every layer may use, with no import of the rest of the package: the declarations of
parameters (declarations), the units of lab recordings (units) and the Ctrl-C handling of a
process (interrupts)."""

"""In-process simulation: input signals, open and closed loop, bags of the results."""

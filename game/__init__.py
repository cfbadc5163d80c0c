"""The pure domain of HaptiNet: trajectories, the shared world, coupling laws, scoring, metrics.

Nothing in this package does I/O, reads a clock or opens a socket: every function and ``step``
takes time as an argument, so the same code runs in real time and in virtual time.
"""

"""Real robot terminals over USB serial: the board protocol, its firmware model and an emulator.

``protocol`` is the wire format (``docs/device-protocol.md``), ``firmware`` the board's firmware
as a sans-IO state machine, ``board`` the emulated board (firmware + simulated plant and person +
fault knobs) and ``emulator`` the process that serves it on a pseudo-terminal.
"""

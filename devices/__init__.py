"""Robot terminals: the device interface and drivers, simulated people, the terminal step."""

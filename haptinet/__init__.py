"""HaptiNet: networked haptic robots for cooperative rehabilitation. ``haptinet`` is the CLI."""

__version__ = "0.1.0"

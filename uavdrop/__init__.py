"""uavdrop: track a moving ground target with a cable-suspended load and release it onto it."""

__version__ = "0.1.0"

"""vadapt: design and verification of adaptive flight controllers."""

__version__ = "0.1.0"

"""panelnav: the command line and the configuration shared by every process."""

__version__ = "0.1.0"

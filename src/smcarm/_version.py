"""The package version, in a module of its own: what reads it imports no other module."""

__version__ = "0.3.0"

"""VNPS: visual navigation and positioning for drones without GPS."""

__version__ = "0.1.0"

"""msdoas: the Deep Multi-Shot DoAS pipeline for appearance-based multi-person tracking."""

__version__ = "0.1.0"

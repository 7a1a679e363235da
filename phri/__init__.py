"""Command-line entry point of the pHRI experiment console."""

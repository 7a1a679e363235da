"""Data shared by every process: configs, message types, MCAP recording, ledger, export, metrics."""

"""Trial files: one MCAP file per trial, written, read and recovered after a crash."""

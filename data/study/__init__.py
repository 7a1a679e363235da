"""A study's records: subject and session ids, the SQLite ledger, NASA TLX scoring, and the
per-subject BIDS-like export."""

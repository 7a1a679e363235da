"""What crosses the network: Zenoh keys, session set-up and the wire messages (JSON)."""

"""Analysis: the paper's metrics, tables and figures from simulated or recorded trials, and the
reports of studies and sweeps."""

"""Data shipped with the package (the tuned PID gains)."""

"""Classical control: Eq. 29's PID, the fixed-gain PID and sliding mode (SPEC §5)."""

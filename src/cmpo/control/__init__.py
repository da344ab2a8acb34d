"""Classical control: the gain-scheduled PID of Eq. 29, fixed-gain PID and sliding mode (SPEC §5)."""

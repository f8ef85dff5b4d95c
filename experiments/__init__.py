"""Campaign and rig files (data): the report's sweeps, identification, tuning, the simulated rig."""

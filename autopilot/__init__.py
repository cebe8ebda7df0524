"""rhcflight: autopilot."""

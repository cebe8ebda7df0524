"""rhcflight: sitl."""

"""rhcflight: ground."""

"""Layer 0: helpers every layer may use (project paths, atomic writes, provenance)."""

"""The SQL home (placeholder; replaced by the loader)."""

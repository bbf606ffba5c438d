"""Reports rebuilt from run directories: curves, tables (more to come: stats, claims)."""

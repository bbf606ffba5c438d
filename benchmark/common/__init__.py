"""What every stage uses, written once: ``fileio`` (the one atomic write), ``provenance``
(where a result came from) and ``seeding`` (every seed of a run and of a demonstration
dataset, derived from one root seed)."""

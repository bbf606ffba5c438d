"""The run stage: re-evaluating and rendering a run's kept policies."""

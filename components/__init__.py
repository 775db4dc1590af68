"""Research code of the reproduction: plain Python and torch, never Dagster."""

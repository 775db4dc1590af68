"""The Dagster layer: assets, IO manager, checks, sensors. No math lives here."""

"""Demonstration collection and the on-disk dataset format."""

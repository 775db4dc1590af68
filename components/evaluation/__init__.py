"""Receding-horizon closed-loop evaluation (Algorithm 1) and the method registry."""

"""Batched Kalman beliefs, tracking metrics (eq. 2) and reward labels (eq. 8)."""

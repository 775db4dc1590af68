"""Floor plans, robot, field-of-view sensor, targets and the tracking environment (paper section III-A)."""

"""The three expert planners pi1-pi3 (paper section III-B), RRT* through OMPL and pure pursuit."""

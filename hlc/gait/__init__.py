"""Gait core (issue 7): Cruse leg coordination (`cruse`), foot trajectories (`trajectory`),
footfall statistics (`analysis`). Pure, deterministic step functions; no daemon wiring yet."""

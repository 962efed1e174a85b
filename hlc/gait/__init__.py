"""Gait core: Cruse leg coordination (`cruse`), foot trajectories (`trajectory`),
footfall statistics (`analysis`). Pure, deterministic step functions; no daemon wiring yet."""

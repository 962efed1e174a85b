"""MCAP logs of a robot3 run: schemas, the writer behind a non-blocking hand-off, readers."""

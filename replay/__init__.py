"""Replays of recorded runs: the LLC re-run tick by tick on a run's inputs (`replay.llc`), the HLC
fed a run's recorded link (`replay.hlc`), and what both read of a run (`replay.run`)."""

"""What deploying robot3 to two machines takes beyond the package: the systemd units
(`systemd/`), the systemd notify protocol the daemons speak (`sdnotify`), the Foxglove layout
(`foxglove/`)."""

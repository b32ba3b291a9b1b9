"""The systemd unit and udev rules nbs-edge ships (package data: ``nbs-edge examples DIR`` copies them)."""

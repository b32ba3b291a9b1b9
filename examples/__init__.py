"""Example configs and the Foxglove layout nbs-edge ships (package data: ``nbs-edge examples DIR`` copies them)."""

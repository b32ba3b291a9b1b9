"""Real device drivers (vendor SDKs imported lazily inside each module)."""

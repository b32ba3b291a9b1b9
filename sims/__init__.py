"""Twins of every device and the synthetic worlds they render (mock-hardware mode)."""

"""The asyncio supervisor: capture, training (own thread), selection, motion, recording and health under budgets."""

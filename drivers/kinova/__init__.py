"""Kinova Gen3 over the Kortex TCP/UDP protocol: codec, asyncio client, HAL arm."""

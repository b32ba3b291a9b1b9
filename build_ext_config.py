"""C extensions built by the package build (the CPU splat kernel). Kept apart from setup.py so tests can read the flags."""

from setuptools import Extension


def extension_modules() -> list[Extension]:
    return []

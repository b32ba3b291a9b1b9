"""Device factories for the HAL contract suites: one module per family of implementations.

Each module defines any of ``CAMERAS``, ``TACTILES``, ``ARMS``, ``SAFETY``: lists of
``(name, factory)``. ``factory()`` returns either an unconnected device, or an async context
manager that yields one (for backends that need a server running in the same event loop).
``COVERS`` (kind -> backend types) names the registry backends the module's entries implement;
``tests/contract/test_registry_coverage.py`` checks that every backend is covered.
"""

"""The core tests' one collection rule: the conformance kit's tests are generated, so they cannot be decorated."""

import pytest

SLOW_KINDS = ("[backbone-dinov2]",)  # built at its default variant, ViT-B/14: seconds on a CPU


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "TestBuiltinConformance::test_builds_from_defaults" in item.nodeid and item.nodeid.endswith(SLOW_KINDS):
            item.add_marker(pytest.mark.slow)

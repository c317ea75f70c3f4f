"""The example head passes LetsMap's conformance suite (``letsmap.testing``), as every plugin package should."""

from letsmap.testing import KindConformance


class TestConformance(KindConformance):
    providers = ("letsmap-example-head",)

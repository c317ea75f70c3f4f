"""The example backbone passes LetsMap's conformance kit (``letsmap.testing``): every path the model takes."""

from letsmap.testing import KindConformance


class TestConformance(KindConformance):
    providers = ("letsmap-example-backbone",)

"""The conformance suite every kind of every slot passes, for the built-ins and for third-party plugins.

A plugin package runs it with one test class (pytest collects it; the ``letsmap.testing`` pytest plugin,
loaded through the ``pytest11`` entry point, parametrises it over the registered kinds)::

    from letsmap.testing import KindConformance

    class TestConformance(KindConformance):
        providers = ("letsmap-example-head",)  # the distributions whose kinds to test
"""

from letsmap.testing.conformance import KindConformance

__all__ = ["KindConformance"]

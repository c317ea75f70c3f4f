"""The built-ins run the letsmap.testing conformance suite, as a third-party package does."""

from letsmap.testing import KindConformance


class TestBuiltinConformance(KindConformance):
    providers = ("letsmap",)
    configs = {  # dataset roots: only validated here (a dataset builds from files, see tests/data)
        "kitti360": {"root": "data/kitti360"},
        "kitti_odometry": {"root": "data/kitti_odometry"},
        "nuscenes": {"root": "data/nuscenes"},
    }

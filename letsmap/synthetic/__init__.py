"""Procedural synthetic driving world written in the KITTI-360 + KITTI-360-BEV layouts."""

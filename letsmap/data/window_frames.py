"""Which frame each image of a temporal window shows: its timestep's offset plus its camera's offset.

A window starting at a reference frame takes the image of camera c at timestep t from the frame
``timesteps[t] + camera_offsets[c]`` frames later (negative: earlier). KITTI-360's side fisheyes
look left and right, so at the reference frame they see almost nothing of what image_00 sees;
some metres of ego motion later they do (BehindTheScenes pairs them 10 frames later). Camera 0's
offset must be 0: its image at timestep 0 is the labelled reference view.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence


def check_camera_offsets(cameras: Sequence[str], camera_offsets: Mapping[str, int]) -> None:
    """Refuse an offset for the reference camera (camera 0), naming the field."""
    offset = camera_offsets.get(cameras[0], 0)
    if offset:
        raise ValueError(
            f"camera_frame_offsets: {cameras[0]} is camera 0, the reference view of the labels and the voxel "
            f"grid, so its offset must be 0 (got {offset}); offset the other cameras instead"
        )


def window_offsets(
    timesteps: Sequence[int], cameras: Sequence[str], camera_offsets: Mapping[str, int]
) -> list[list[int]]:
    """``[T][C]`` frame offsets from the reference frame of every image of a window."""
    return [[step + camera_offsets.get(camera, 0) for camera in cameras] for step in timesteps]

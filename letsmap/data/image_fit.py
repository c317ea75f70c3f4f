"""Fit a decoded camera image to the recipe's image size and adjust its intrinsics to match.

Two modes: ``stretch`` resizes to exactly ``(H, W)`` (pixels may become non-square, as SkyEye's
front resize); ``cover_crop`` scales uniformly until the image covers ``(H, W)`` and crops the
centre. Intrinsics follow ``letsmap.geometry.camera`` (pixel centres at integers).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import torch

from letsmap.geometry.camera import crop_intrinsics, resize_intrinsics

FitMode = Literal["stretch", "cover_crop"]


@dataclass(frozen=True)
class ImageFit:
    """Resize then crop that maps a ``source`` (H, W) image onto a ``target`` (H, W) image."""

    source: tuple[int, int]
    target: tuple[int, int]
    resized: tuple[int, int]  # (H, W) after resizing, before the crop
    top: int
    left: int

    @classmethod
    def plan(cls, source: tuple[int, int], target: tuple[int, int], mode: FitMode) -> ImageFit:
        if mode == "stretch":
            return cls(source, target, target, 0, 0)
        scale = max(target[0] / source[0], target[1] / source[1])
        resized = (max(target[0], round(source[0] * scale)), max(target[1], round(source[1] * scale)))
        return cls(source, target, resized, (resized[0] - target[0]) // 2, (resized[1] - target[1]) // 2)

    def image(self, image: np.ndarray) -> np.ndarray:
        """``[h, w, 3]`` uint8 with h, w = source -> ``[H, W, 3]`` (area filter down, linear up)."""
        if image.shape[:2] != self.source:
            raise ValueError(f"ImageFit planned for {self.source}, got an image of {image.shape[:2]}")
        if self.resized != self.source:
            shrinking = self.resized[0] * self.resized[1] < self.source[0] * self.source[1]
            interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
            image = cv2.resize(image, (self.resized[1], self.resized[0]), interpolation=interpolation)
        return image[self.top : self.top + self.target[0], self.left : self.left + self.target[1]]

    def intrinsics(self, intrinsics: np.ndarray) -> np.ndarray:
        """``[3, 3]`` intrinsics of the source image -> those of the fitted image (float64)."""
        k = torch.as_tensor(intrinsics, dtype=torch.float64)
        k = crop_intrinsics(resize_intrinsics(k, self.source, self.resized), self.top, self.left)
        return k.numpy()

    def nearest(self, mask: np.ndarray) -> np.ndarray:
        """Label mask or depth map ``[h, w]`` -> ``[H, W]`` by nearest neighbour (values are not blended)."""
        if mask.shape[:2] != self.source:
            raise ValueError(f"ImageFit planned for {self.source}, got a mask of {mask.shape[:2]}")
        if self.resized != self.source:
            mask = cv2.resize(mask, (self.resized[1], self.resized[0]), interpolation=cv2.INTER_NEAREST)
        return mask[self.top : self.top + self.target[0], self.left : self.left + self.target[1]]

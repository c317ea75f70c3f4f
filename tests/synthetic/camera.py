"""The level test camera of the synthetic-world tests: 48x160 pixels, focal 60 px, 1.55 m over the ground."""

from __future__ import annotations

import numpy as np

HEIGHT, WIDTH, FOCAL, CAMERA_HEIGHT = 48, 160, 60.0, 1.55
INTRINSICS = np.array([[FOCAL, 0, (WIDTH - 1) / 2], [0, FOCAL, (HEIGHT - 1) / 2], [0, 0, 1.0]])

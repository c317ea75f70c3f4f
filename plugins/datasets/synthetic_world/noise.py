"""Value noise anchored in surface coordinates, faded by pixel footprint against aliasing.

A surface point gets its texture from a fixed lattice of random values (a seeded table)
interpolated at its own 2D surface coordinates, so it looks the same from every view: the
photometric consistency the method relies on. An octave whose lattice cell is smaller than
the pixel footprint on the surface is faded out (a cheap mip-map), otherwise distant or
grazing surfaces would alias into per-frame flicker.
"""

from __future__ import annotations

import numpy as np

_TABLE_SIZE = 256


class ValueNoise:
    """Smooth 2D value noise from a seeded ``[256, 256]`` lattice (tiles every 256 cells)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.table = (rng.random(_TABLE_SIZE * _TABLE_SIZE, dtype=np.float32) - np.float32(0.5)).ravel()

    def octave(self, a: np.ndarray, b: np.ndarray, cell: float) -> np.ndarray:
        """Noise in [-0.5, 0.5] at surface coordinates ``a, b`` [N] (m) with lattice ``cell`` (m)."""
        sa = a * np.float32(1.0 / cell)
        sb = b * np.float32(1.0 / cell)
        fa0, fb0 = np.floor(sa), np.floor(sb)
        fa, fb = sa - fa0, sb - fb0
        wa = fa * fa * (np.float32(3.0) - np.float32(2.0) * fa)  # smoothstep: C1 across cells
        wb = fb * fb * (np.float32(3.0) - np.float32(2.0) * fb)
        mask = np.int32(_TABLE_SIZE - 1)
        ia = fa0.astype(np.int32) & mask
        ib = fb0.astype(np.int32) & mask
        ia1, ib1 = (ia + 1) & mask, (ib + 1) & mask
        row0, row1 = ia * np.int32(_TABLE_SIZE), ia1 * np.int32(_TABLE_SIZE)
        t = self.table
        v00, v01 = t.take(row0 + ib), t.take(row0 + ib1)
        v10, v11 = t.take(row1 + ib), t.take(row1 + ib1)
        top = v00 + (v01 - v00) * wb
        bottom = v10 + (v11 - v10) * wb
        return top + (bottom - top) * wa

    def fbm(self, a: np.ndarray, b: np.ndarray, footprint: np.ndarray, cells: tuple[float, ...]) -> np.ndarray:
        """Sum of octaves (amplitude halving per octave) at ``a, b`` [N]; ``footprint`` [N] (m/pixel)."""
        total = np.zeros_like(a)
        amplitude = np.float32(1.0)
        for cell in cells:
            # full strength while a cell spans >= 3 pixels, gone once it spans <= 1.5 pixels
            fade = np.clip(np.float32(cell / 1.5) / footprint - np.float32(1.0), 0.0, 1.0).astype(np.float32)
            offset = np.float32(37.0 * cell)  # decorrelates octaves that share the table
            live = np.flatnonzero(fade > 0)  # fine octaves vanish on most far or grazing pixels
            total[live] += amplitude * fade[live] * self.octave(a[live] + offset, b[live] - offset, cell)
            amplitude *= np.float32(0.5)
        return total

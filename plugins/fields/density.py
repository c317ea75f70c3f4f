"""Image-conditioned density field (pixelNeRF / BehindTheScenes style) of the geometric pathway.

For a point x in the reference camera: project it to u_x, sample the adapter's feature f(u_x)
(bilinear, border padding), encode the normalised projection and the normalised inverse (or log)
distance with sinusoids gamma, and map [f, gamma] through a 2-layer MLP; sigma = softplus. Points
behind the camera or projecting outside the image have sigma = 0: the image says nothing about them.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import Tensor, nn

from letsmap.api import (
    DensityField,
    FeatureMap,
    FieldBuilder,
    PluginSpec,
    Projection,
    hookimpl,
    map_chunks,
    pixels_to_grid,
    project,
    resize_intrinsics,
    sample_pixels,
    spec,
)


class DensityFieldConfig(BaseModel):
    """Defaults from BehindTheScenes: 64 hidden, 6 frequencies (1.5 * 2^k), 3-80 m, 64 samples linear in disparity."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["density"] = "density"
    hidden: int = Field(64, ge=1)
    frequencies: int = Field(6, ge=0)
    base_frequency: float = Field(1.5, gt=0)
    near: float = Field(3.0, gt=0)
    far: float = Field(80.0, gt=0)
    samples_per_ray: int = Field(64, ge=2)
    spacing: Literal["disparity", "depth", "log"] = "disparity"  # of the samples along a ray
    distance_code: Literal["inverse", "log"] = "inverse"  # what the sinusoids encode of the distance
    initial_depth: float | None = Field(None, gt=0, description="None: default init; else sigma starts ~1/depth")
    chunk_size: int = Field(65536, ge=1)  # points per MLP evaluation

    @model_validator(mode="after")
    def _near_before_far(self) -> DensityFieldConfig:
        if self.far <= self.near:
            raise ValueError(f"far ({self.far}) must be larger than near ({self.near})")
        return self


def sinusoidal_encoding(x: Tensor, frequencies: int, base: float) -> Tensor:
    """``[..., D]`` -> ``[..., D * (1 + 2 * frequencies)]``: x, sin(base 2^k x), cos(base 2^k x)."""
    scales = base * 2.0 ** torch.arange(frequencies, dtype=x.dtype, device=x.device)  # [F]
    angles = (x[..., None] * scales).flatten(-2)  # [..., D * F]
    return torch.cat([x, torch.sin(angles), torch.cos(angles)], dim=-1)


class ImageConditionedDensity(DensityField):
    """sigma(x) = softplus(MLP([f(u_x), gamma(u_x, d_x)])), chunked over points (``mlp``: Linear, ReLU, Linear).

    The first layer is evaluated in two sums that give the same value with far less work: its feature
    half is applied to the feature map before sampling (bilinear sampling is linear: sample(W_f F) =
    W_f sample(F), and the map has far fewer pixels than there are points), and its code half splits
    into an image part (u, v) and a distance part (d). Along camera rays (``along_rays``) every sample
    of a ray projects to the same pixel, so the image part is computed once per ray, not per sample.
    The per-sample sum and its ReLU are written in place (neither backward needs the values they
    overwrite): the ``[B, r, S, hidden]`` passes are the field's largest cost on a CPU.
    Points are projected with the intrinsics resized to the feature map, as the lifting projects them: at
    the voxel centres both sample the same pixels, and an ONNX export computes their gather indices and
    bilinear weights once (``letsmap.deploy.onnx_export.fold_constants``).
    """

    def __init__(self, config: DensityFieldConfig, in_channels: int) -> None:
        super().__init__()
        self.near, self.far, self.samples_per_ray = config.near, config.far, config.samples_per_ray
        self.spacing, self.distance_code = config.spacing, config.distance_code
        self.frequencies, self.base_frequency = config.frequencies, config.base_frequency
        self.chunk_size = config.chunk_size
        self.in_channels = in_channels
        code_width = 3 * (1 + 2 * config.frequencies)
        self.mlp = nn.Sequential(
            nn.Linear(in_channels + code_width, config.hidden), nn.ReLU(inplace=True), nn.Linear(config.hidden, 1)
        )
        if config.initial_depth is not None:
            self._start_at(config.initial_depth)

    def forward(self, features: FeatureMap, points: Tensor, intrinsics: Tensor, image_size: tuple[int, int]) -> Tensor:
        projected = self._projected_features(features)
        feature_intrinsics = resize_intrinsics(intrinsics, image_size, projected.features.shape[-2:])

        def density(chunk: Tensor) -> Tensor:  # [B, n, 3] -> [B, n]
            image, inside = self._image_part(projected, project(chunk, feature_intrinsics))
            return self._sigma(self._distance_part(chunk.norm(dim=-1)).add_(image), inside)

        return map_chunks(density, points, chunk_size=self.chunk_size, dim=1)  # [B, N]

    def along_rays(
        self,
        features: FeatureMap,
        directions: Tensor,
        distances: Tensor,
        intrinsics: Tensor,
        image_size: tuple[int, int],
    ) -> Tensor:
        samples = distances.shape[-1]
        projected = self._projected_features(features)
        feature_intrinsics = resize_intrinsics(intrinsics, image_size, projected.features.shape[-2:])

        def density(rays: Tensor) -> Tensor:  # [B, r, 3 + S] -> [B, r, S]
            image, inside = self._image_part(projected, project(rays[..., :3], feature_intrinsics))
            hidden = self._distance_part(rays[..., 3:]).add_(image[..., None, :])  # [B, r, S, hidden]
            return self._sigma(hidden, inside[..., None])

        rays = torch.cat([directions, distances.to(directions.dtype)], dim=-1)  # [B, R, 3 + S]
        return map_chunks(density, rays, chunk_size=max(1, self.chunk_size // samples), dim=1)  # [B, R, S]

    def _projected_features(self, features: FeatureMap) -> FeatureMap:
        """The first layer's feature half applied to the map once per call: ``[B, hidden, h, w]``, same stride."""
        weight = self.mlp[0].weight[:, : self.in_channels]  # [hidden, C]
        return FeatureMap(F.conv2d(features.features, weight[:, :, None, None]), stride=features.stride)

    def _image_part(self, projected: FeatureMap, projection: Projection) -> tuple[Tensor, Tensor]:
        """First-layer terms of f(u) and gamma(u, v) at projections ``[B, N]`` in pixels of the feature map:
        ``[B, N, hidden]``, inside ``[B, N]``.

        ``projected``: ``_projected_features`` of the adapter's map. Points behind the camera or projecting
        outside the image are not inside (sigma 0 there).
        """
        sampled = sample_pixels(projected.features, projection.uv)  # values [B, hidden, N], valid [B, 1, N]
        inside = sampled.valid[:, 0] & (projection.depth > 1e-3)
        grid = pixels_to_grid(projection.uv, *projected.features.shape[-2:])
        code = sinusoidal_encoding(grid, self.frequencies, self.base_frequency)
        image = sampled.values.transpose(1, 2) + F.linear(code, self._code_weight((0, 1)), self.mlp[0].bias)
        return image, inside

    def _distance_part(self, distance: Tensor) -> Tensor:
        """The first layer's term of gamma(d) for distances ``[...]``: ``[..., hidden]``."""
        normalised = self._normalised_distance(distance.clamp(min=1e-3))[..., None]
        return F.linear(sinusoidal_encoding(normalised, self.frequencies, self.base_frequency), self._code_weight((2,)))

    def _code_weight(self, dims: tuple[int, ...]) -> Tensor:
        """The first layer's columns that read the code of the inputs ``dims`` of (u, v, d).

        ``sinusoidal_encoding`` of (u, v, d) lays out [x_0..x_2, sin(x_j 2^k) j-major, cos(x_j 2^k) j-major].
        """
        frequencies = self.frequencies
        columns = list(dims)
        for offset in (3, 3 + 3 * frequencies):
            columns += [offset + j * frequencies + k for j in dims for k in range(frequencies)]
        return self.mlp[0].weight[:, [self.in_channels + c for c in columns]]

    def _sigma(self, hidden: Tensor, inside: Tensor) -> Tensor:
        """softplus of the last layer over the first layer's sum ``[..., hidden]``; 0 where not ``inside``.

        The last layer (hidden -> 1) runs as a matrix-vector product: its backward is then an outer
        product, where a Linear's is a matrix product of inner size 1, several times slower on a CPU.
        """
        last = self.mlp[2]
        sigma = F.softplus(torch.matmul(self.mlp[1](hidden), last.weight[0]) + last.bias[0])
        return torch.where(inside, sigma, torch.zeros_like(sigma))

    def _start_at(self, depth: float) -> None:
        """Initialise the output bias so sigma starts near 1 / ``depth``: rays first end around ``depth``.

        With the default init sigma starts near softplus(0) = 0.69 / m, every ray ends within 1-2 m of
        the camera, and a photometric loss starts where views disagree most (largest disparities).
        """
        sigma = 1.0 / depth
        with torch.no_grad():
            self.mlp[-1].weight.mul_(0.1)
            self.mlp[-1].bias.fill_(math.log(math.expm1(sigma)))

    def _normalised_distance(self, distance: Tensor) -> Tensor:
        """Distance -> [-1, 1], 1 at near and -1 at far, linear in inverse distance or in log distance.

        Inverse (BehindTheScenes) squeezes everything past a few times ``near`` next to -1 (1-40 m:
        10-40 m share 10 % of the range); log gives every octave of distance the same share.
        """
        if self.distance_code == "log":
            return 1 - 2 * torch.log(distance / self.near) / math.log(self.far / self.near)
        return (1 / distance - 1 / self.far) / (1 / self.near - 1 / self.far) * 2 - 1


def build_density_field(config: DensityFieldConfig) -> FieldBuilder:
    """The part builder: binds the config, receives the geometric adapter's channel count."""
    return partial(ImageConditionedDensity, config)


@hookimpl
def letsmap_fields() -> list[PluginSpec]:
    return [
        spec(
            DensityFieldConfig,
            build_density_field,
            "image-conditioned density field: 2-layer MLP on sampled features + sinusoidal code",
            capabilities={"output": "sigma >= 0 (softplus)", "encoding": "sin/cos of (u, v, inverse distance)"},
        )
    ]

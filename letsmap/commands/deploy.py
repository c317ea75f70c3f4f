"""Deployment commands: ``letsmap infer`` (images or a clip, PyTorch or ONNX Runtime) and ``letsmap export``.

Exit codes: 0 done, 1 a checkpoint / input / export problem (named in one message). Neither command
writes over one of its inputs nor over a file it did not write (``--overwrite`` allows the latter), and
neither leaves half a file behind (``letsmap.deploy.outputs``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer

from letsmap.commands.context import plugins_loaded
from letsmap.data.formats.video import VIDEO_SUFFIXES
from letsmap.deploy.bev_images import DEFAULT_MAX_PIXELS, Intrinsics, check_intrinsics, infer_images
from letsmap.deploy.onnx_export import export_onnx, is_letsmap_model
from letsmap.deploy.outputs import check_output
from letsmap.deploy.predictor import BevPredictor
from letsmap.deploy.video import write_bev_video

EXIT_PROBLEM = 1
Runtime = Literal["torch", "onnx"]


def _fail(message: str) -> typer.Exit:
    typer.echo(message, err=True)
    return typer.Exit(EXIT_PROBLEM)


def parse_intrinsics(text: str | None) -> Intrinsics | None:
    """'fx,fy,cx,cy' -> four floats; a message naming --intrinsics otherwise."""
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4:
        raise _fail(f"--intrinsics: expected finite fx,fy,cx,cy with fx, fy > 0, got {text!r}")
    parsed = (values[0], values[1], values[2], values[3])
    try:
        check_intrinsics(parsed)
    except ValueError as error:
        raise _fail(str(error)) from None
    return parsed


def load_predictor(checkpoint: Path, runtime: Runtime) -> BevPredictor:
    """The PyTorch model of a ``.safetensors`` checkpoint, or an exported ``.onnx`` model in ONNX Runtime."""
    if runtime == "onnx":
        from letsmap.deploy.onnx_runtime import OnnxPredictor

        return OnnxPredictor(checkpoint)
    if checkpoint.suffix == ".onnx":
        raise ValueError(f"{checkpoint}: an ONNX model runs with --runtime onnx")
    from letsmap.deploy.predictor import torch_predictor

    return torch_predictor(checkpoint, plugins_loaded())


def infer_command(
    inputs: Annotated[list[Path], typer.Argument(help="Front images, or one clip (video file or frame folder).")],
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="A finetuned .safetensors (or, for onnx, .onnx).")],
    out: Annotated[Path, typer.Option("--out", help="Folder for <image>_bev.png|.npy, or a video file for a clip.")],
    runtime: Annotated[str, typer.Option(help="torch (the checkpoint) or onnx (a 'letsmap export' model).")] = "torch",
    intrinsics: Annotated[
        str | None, typer.Option(help="fx,fy,cx,cy of the given images (default: the training camera's).")
    ] = None,
    fit: Annotated[str, typer.Option(help="stretch or cover_crop onto the training image size.")] = "cover_crop",
    max_pixels: Annotated[
        int, typer.Option(min=1, help="Refuse larger images or clip frames (checked before decoding).")
    ] = DEFAULT_MAX_PIXELS,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing video at --out.")] = False,
) -> None:
    """Predict BEV maps: per image a palette PNG and a uint8 class array, or for a clip a side-by-side video
    (input | depth | BEV map with a legend) when --out is a video file."""
    parsed = parse_intrinsics(intrinsics)
    if fit not in ("stretch", "cover_crop"):
        raise _fail(f"--fit: expected stretch or cover_crop, got {fit!r}")
    if runtime not in ("torch", "onnx"):
        raise _fail(f"--runtime: expected torch or onnx, got {runtime!r}")
    video = out.suffix.lower() in VIDEO_SUFFIXES
    clip_like = [p for p in inputs if p.is_dir() or p.suffix.lower() in VIDEO_SUFFIXES]
    if video and len(inputs) != 1:
        raise _fail(f"--out {out}: a video is written from one clip (a video file or a folder of frames)")
    if clip_like and not video:
        raise _fail(f"{clip_like[0]}: a clip writes a video: give --out a video file ({', '.join(VIDEO_SUFFIXES)})")
    if video:  # an existing video cannot be told apart from the user's own: --overwrite says so
        check_output(out, [*inputs, checkpoint], ours=lambda _: False, overwrite=overwrite)
    predictor = load_predictor(checkpoint, runtime)  # type: ignore[arg-type]  # errors: commands.error_report
    if video:
        report = write_bev_video(predictor, inputs[0], out, parsed, fit, max_pixels=max_pixels)  # type: ignore[arg-type]
        typer.echo(f"wrote {out}: {report.frames} frames of {report.size[1]}x{report.size[0]}")
        return
    written = infer_images(predictor, inputs, out, parsed, fit, max_pixels)  # type: ignore[arg-type]
    typer.echo(f"wrote {len(written)} files to {out}")


def export_command(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="A finetuned .safetensors checkpoint.")],
    out: Annotated[Path, typer.Option("--out", help="The model file to write, e.g. model.onnx.")],
    format_: Annotated[str, typer.Option("--format", help="Export format (onnx).")] = "onnx",
    sample: Annotated[
        Path | None, typer.Option(help="An image for the parity check (default: seeded noise).")
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an existing file at --out that is not an earlier export.")
    ] = False,
) -> None:
    """Export the BEV inference path (image + intrinsics -> BEV logits), checked against PyTorch on a sample;
    an earlier export at --out is replaced, any other file only with --overwrite."""
    if format_ != "onnx":
        raise _fail(f"--format: only onnx is supported, got {format_!r}")
    check_output(out, [checkpoint, *([sample] if sample else [])], ours=is_letsmap_model, overwrite=overwrite)
    report = export_onnx(checkpoint, out, plugins_loaded(), sample)  # errors: one message (commands.error_report)
    typer.echo(
        f"wrote {report.path}: image {report.camera.height}x{report.camera.width}, ONNX Runtime vs PyTorch max abs "
        f"difference {report.parity.max_abs_difference:.2e}, argmax agreement {report.parity.argmax_agreement:.2%}"
    )

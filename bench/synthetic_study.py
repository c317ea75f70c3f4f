"""Tables and plot of the synthetic study from its run folders (recipes/synthetic/*.sweep.toml).

    python bench/synthetic_study.py [--runs runs/synthetic] [--out docs/results] [--seeds 0 1 2]

Reads the ``result.json`` (final finetuning metrics) of the chosen seeds and, for the pretraining
runs, ``eval/pretrain.json`` (depth after pretraining) and ``metrics.jsonl`` (losses). Every pretrained
arm, 1 % included, is finetuned from its seed's pretraining checkpoint by the labels_l2 / labels_l3
sweeps (the same runs for every fraction); the pretraining runs give depth and pretraining losses. Writes
the study's one page, ``synthetic_study.md``, and its plot ``synthetic_study.png`` (drawn with OpenCV), replacing
any earlier ones.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

FRACTIONS = (0.01, 0.05, 0.1, 1.0)
CLASSES = ("road", "sidewalk", "building", "terrain", "person", "two-wheeler", "car", "truck")


@dataclass(frozen=True)
class Arm:
    """The seed runs of one arm: their folders, final finetuning metrics and the pretraining runs they start from."""

    folders: list[Path]
    metrics: list[dict[str, float]]
    pretraining: list[Path] = field(default_factory=list)  # seed by seed; empty without pretraining

    def values(self, key: str) -> list[float]:
        return [m[key] for m in self.metrics]


def read_arm(folder: Path, seeds: list[int], pretraining: Path | None = None) -> Arm:
    """The ``seed<k>/result.json`` of the chosen seeds that finished, in seed order, and their
    ``pretraining/seed<k>`` runs."""
    done = [k for k in seeds if (folder / f"seed{k}" / "result.json").is_file()]
    metrics = [json.loads((folder / f"seed{k}" / "result.json").read_text())["metrics"] for k in done]
    started_from = [pretraining / f"seed{k}" for k in done] if pretraining is not None else []
    return Arm([folder / f"seed{k}" for k in done], metrics, started_from)


def mean_std(values: list[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def cell(values: list[float], scale: float = 100.0, digits: int = 2, count: bool = False) -> str:
    """``mean ± std`` (and ``(n=...)`` if asked), or ``n/a`` where no run finished."""
    if not values:
        return "n/a"
    mean, std = mean_std([v * scale for v in values])
    return f"{mean:.{digits}f} ± {std:.{digits}f}" + (f" (n={len(values)})" if count else "")


def last_pretrain_eval(run: Path) -> dict[str, float]:
    """Depth metrics of the pretraining stage's last evaluation of the model (not a prior's row)."""
    evaluations = json.loads((run / "eval" / "pretrain.json").read_text())
    return [metrics for label, metrics in evaluations.items() if not label.startswith("prior: ")][-1]


def logged(run: Path, stage: str, key: str) -> list[tuple[int, float]]:
    """(step, value) of one logged training quantity of a stage."""
    points = []
    for line in (run / "metrics.jsonl").read_text().splitlines():
        record = json.loads(line)
        if record.get("stage") == stage and key in record and "step" in record:
            points.append((int(record["step"]), float(record[key])))
    return points


def window_mean(points: list[tuple[int, float]], first: bool, count: int = 5) -> float:
    chosen = points[:count] if first else points[-count:]
    return statistics.fmean(v for _, v in chosen) if chosen else math.nan


def components_table(arms: dict[str, Arm]) -> list[str]:
    lines = [
        "| Arm | mIoU | Road | Sidewalk | Building | Terrain | Car | depth AbsRel after pretraining | "
        "δ<1.25 after pretraining |",
        "|---|:-:|:-:|:-:|:-:|:-:|:-:|:-:|:-:|",
    ]
    for name, arm in arms.items():
        depth = [last_pretrain_eval(f) for f in arm.pretraining if (f / "eval" / "pretrain.json").is_file()]
        abs_rel = cell([d["depth/abs_rel"] for d in depth], 1.0, 3) if depth else "- (no pretraining)"
        delta = cell([d["depth/delta1"] for d in depth]) if depth else "-"
        classes = [cell(arm.values(f"iou/{c}")) for c in ("road", "sidewalk", "building", "terrain", "car")]
        miou = cell(arm.values("miou"), count=True)
        lines.append(f"| {name} | {miou} | {' | '.join(classes)} | {abs_rel} | {delta} |")
    return lines


def fractions_table(scratch: dict[float, Arm], pretrained: dict[float, Arm]) -> list[str]:
    lines = ["| Labels | No pretraining (L1) | Pretrained (L3) | Δ mean | clear margin? |", "|---|:-:|:-:|:-:|:-:|"]
    for fraction in FRACTIONS:
        a, b = scratch[fraction].values("miou"), pretrained[fraction].values("miou")
        (ma, sa), (mb, sb) = mean_std(a), mean_std(b)
        margin = "n/a" if not (a and b) else ("yes" if mb - sb > ma else ("no (L1 ahead)" if ma - sa > mb else "no"))
        cells = [cell(a, count=True), cell(b, count=True), f"{100 * (mb - ma):+.2f}", margin]
        lines.append(f"| {100 * fraction:g} % | {' | '.join(cells)} |")
    return lines


def training_table(arms: dict[str, Arm]) -> list[str]:
    """Overfitting check: finetuning loss at the start and the end (mean of the first/last 5 logs)."""
    lines = ["| Arm | finetune loss, first 50 steps | finetune loss, last 50 steps | val mIoU |", "|---|:-:|:-:|:-:|"]
    for name, arm in arms.items():
        start = [window_mean(logged(f, "finetune", "loss"), True) for f in arm.folders]
        end = [window_mean(logged(f, "finetune", "loss"), False) for f in arm.folders]
        lines.append(f"| {name} | {cell(start, 1.0, 3)} | {cell(end, 1.0, 3)} | {cell(arm.values('miou'))} |")
    return lines


def pretraining_table(arms: dict[str, Arm]) -> list[str]:
    """Pretraining losses and the depth of the training batches, first vs last 50 steps."""
    keys = ("loss/photometric", "loss/tmae", "photometric/depth_abs_rel")
    lines = [
        "| Arm | " + " | ".join(f"{k} first → last 50 steps" for k in keys) + " |",
        "|---|" + ":-:|" * len(keys),
    ]
    for name, arm in arms.items():
        cells = []
        for key in keys:
            first = [window_mean(logged(f, "pretrain", key), True) for f in arm.pretraining]
            last = [window_mean(logged(f, "pretrain", key), False) for f in arm.pretraining]
            first, last = [v for v in first if not math.isnan(v)], [v for v in last if not math.isnan(v)]
            cells.append(f"{cell(first, 1.0, 3)} → {cell(last, 1.0, 3)}" if first else "-")
        lines.append(f"| {name} | {' | '.join(cells)} |")
    return lines


# --- the plot (OpenCV) ----------------------------------------------------------------------------

WHITE, BLACK, GREY = (255, 255, 255), (0, 0, 0), (200, 200, 200)
COLOURS = {"No pretraining (L1)": (60, 60, 220), "Pretrained (L3)": (200, 120, 30), "L2": (40, 160, 40)}


def draw_text(image: np.ndarray, text: str, origin: tuple[int, int], scale: float = 0.45) -> None:
    cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, BLACK, 1, cv2.LINE_AA)


def plot(
    scratch: dict[float, Arm], pretrained: dict[float, Arm], components: dict[str, Arm], seeds: list[int], path: Path
) -> None:
    """Left: mIoU vs label fraction (log x, mean ± std over seeds). Right: L1 / L2 / L3 at 1 %."""
    height, width = 420, 900
    image = np.full((height, width, 3), 255, np.uint8)
    series = {"No pretraining (L1)": scratch, "Pretrained (L3)": pretrained}
    means = [mean_std(a.values("miou")) for s in series.values() for a in s.values() if a.metrics]
    means += [mean_std(a.values("miou")) for a in components.values() if a.metrics]
    top = max((m + s for m, s in means), default=0.5) * 100 * 1.15
    left, right, y0, y1 = 70, 560, 40, 360  # left panel box
    cv2.rectangle(image, (left, y0), (right, y1), BLACK, 1)

    def y_of(value: float) -> int:
        return int(y1 - (y1 - y0) * value * 100 / top)

    def x_of(fraction: float) -> int:
        lo, hi = math.log10(FRACTIONS[0]), math.log10(FRACTIONS[-1])
        return int(left + 30 + (right - left - 60) * (math.log10(fraction) - lo) / (hi - lo))

    for k in range(0, int(top) + 1, 5):
        yy = int(y1 - (y1 - y0) * k / top)
        cv2.line(image, (left, yy), (right, yy), GREY, 1)
        draw_text(image, f"{k}", (left - 28, yy + 4))
    for fraction in FRACTIONS:
        draw_text(image, f"{100 * fraction:g}%", (x_of(fraction) - 12, y1 + 20))
    for offset, (name, arms) in zip((-4, 4), series.items(), strict=True):
        points = []
        for fraction in FRACTIONS:
            values = arms[fraction].values("miou")
            if not values:
                continue
            mean, std = mean_std(values)
            x = x_of(fraction) + offset
            cv2.line(image, (x, y_of(mean - std)), (x, y_of(mean + std)), COLOURS[name], 2)
            cv2.circle(image, (x, y_of(mean)), 4, COLOURS[name], -1)
            points.append((x, y_of(mean)))
        for a, b in zip(points, points[1:], strict=False):
            cv2.line(image, a, b, COLOURS[name], 2, cv2.LINE_AA)
    draw_text(image, f"val mIoU [%] vs BEV labels used (mean +- std, seeds {seeds})", (left, y0 - 15), 0.5)
    for i, name in enumerate(series):
        cv2.line(image, (left + 15, y0 + 20 + 18 * i), (left + 40, y0 + 20 + 18 * i), COLOURS[name], 3)
        draw_text(image, name, (left + 48, y0 + 25 + 18 * i))

    bl, br = 620, 870  # right panel: components at 1 %
    cv2.rectangle(image, (bl, y0), (br, y1), BLACK, 1)
    draw_text(image, "components at 1 % labels", (bl, y0 - 15), 0.5)
    for k in range(0, int(top) + 1, 5):
        cv2.line(image, (bl, y_of(k / 100)), (br, y_of(k / 100)), GREY, 1)
    bar_colours = [COLOURS["No pretraining (L1)"], COLOURS["L2"], COLOURS["Pretrained (L3)"]]
    for i, ((name, arm), colour) in enumerate(zip(components.items(), bar_colours, strict=True)):
        x = bl + 30 + 75 * i
        if arm.metrics:
            mean, std = mean_std(arm.values("miou"))
            cv2.rectangle(image, (x, y_of(mean)), (x + 45, y1), colour, -1)
            cv2.line(image, (x + 22, y_of(mean - std)), (x + 22, y_of(mean + std)), BLACK, 2)
        draw_text(image, name.split(" ")[0], (x + 10, y1 + 20))
    cv2.imwrite(str(path), image)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("runs/synthetic"))
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    runs: Path = args.runs
    seeds: list[int] = args.seeds
    scratch = {f: read_arm(runs / "labels_scratch" / f"fraction={f}", seeds) for f in FRACTIONS}
    both = runs / "pretrain_l3" / "base"
    pretrained = {f: read_arm(runs / "labels_l3" / f"fraction={f}", seeds, both) for f in FRACTIONS}
    geometric = read_arm(runs / "labels_l2" / "fraction=0.01", seeds, runs / "pretrain_l2" / "base")
    components = {
        "L1 (no pretraining)": scratch[0.01],
        "L2 (geometric pathway pretrained)": geometric,
        "L3 (both pathways pretrained)": pretrained[0.01],
    }
    lines = [f"# Synthetic study, seeds {seeds}: tables (generated by bench/synthetic_study.py)", ""]
    lines += ["mIoU / IoU / δ in %, mean ± std over seeds (n = finished seeds).", ""]
    lines += ["## Components at 1 % labels", "", *components_table(components), ""]
    lines += ["## Label fraction, with and without pretraining (val mIoU)", ""]
    lines += ["'clear margin' = pretrained mean minus one std above the other's mean.", ""]
    lines += fractions_table(scratch, pretrained) + [""]
    lines += ["## Pretraining diagnostics (training batches)", "", *pretraining_table(components), ""]
    lines += ["## Finetuning at 1 %: does it overfit the labelled frames?", "", *training_table(components), ""]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "synthetic_study.md").write_text("\n".join(lines) + "\n")
    plot(scratch, pretrained, components, seeds, args.out / "synthetic_study.png")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""Generation speed of the synthetic world: one sequence, 4 cameras, default BEV grid.

Run: python bench/bench_synthetic.py [--frames 1000] [--size 192x640] [--workers 2]
Target (issue 4): 1,000 frames x 4 cameras at 192x640 in under 300 s on 2 cores. Prints the
measured wall time, and when fewer frames are run, a linear extrapolation marked as such. On a
shared machine the wall time depends on the other load, so it also prints the load average and
the CPU seconds used (this process + its workers): CPU seconds / workers is the wall time the
run would take with its cores to itself.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

from letsmap.builtins.datasets.synthetic_world import SynthOptions, generate_dataset

TARGET_FRAMES, TARGET_SECONDS = 1000, 300.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=TARGET_FRAMES)
    parser.add_argument("--size", default="192x640")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    height, width = (int(v) for v in args.size.split("x"))
    options = SynthOptions(seed=args.seed, sequences=1, frames=args.frames, height=height, width=width,
                           workers=args.workers)
    with tempfile.TemporaryDirectory() as folder:
        load_before = os.getloadavg()[0]
        start = time.perf_counter()
        generate_dataset(Path(folder), options)
        seconds = time.perf_counter() - start
        cpu = sum(resource.getrusage(who).ru_utime + resource.getrusage(who).ru_stime
                  for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
        files = sum(1 for p in Path(folder).rglob("*") if p.is_file())
    per_frame = seconds / args.frames
    print(f"{args.frames} frames x 4 cameras at {height}x{width}, {args.workers} workers "
          f"({os.cpu_count()} CPUs visible): {seconds:.1f} s, {per_frame * 1000:.0f} ms/frame, {files} files")
    print(f"load average before/after: {load_before:.1f} / {os.getloadavg()[0]:.1f}; CPU time {cpu:.1f} s "
          f"({cpu / args.frames * 1000:.0f} ms/frame) -> {cpu / args.workers:.1f} s on {args.workers} free cores")
    estimate = per_frame * TARGET_FRAMES
    label = "measured" if args.frames == TARGET_FRAMES else f"EXTRAPOLATED linearly from {args.frames} frames"
    verdict = "meets" if estimate < TARGET_SECONDS else "misses"
    print(f"1000-frame time ({label}): {estimate:.1f} s; target {TARGET_SECONDS:.0f} s; "
          f"ratio target/actual = {TARGET_SECONDS / estimate:.2f}x ({verdict})")


if __name__ == "__main__":
    main()

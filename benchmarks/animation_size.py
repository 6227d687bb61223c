"""Size of the animated run: the GIF of `track --animate` (one robot) and of `compare --animate` (two), 20 s each.

The size depends on the encoder (Pillow) and on matplotlib's drawing, so it is measured here and recorded with their
versions, like a timing, rather than asserted by the tests.

    python benchmarks/animation_size.py [--duration 20]

Writes benchmarks/results/animation.md.
"""

from __future__ import annotations

import argparse
import datetime
import tempfile
from importlib import metadata
from pathlib import Path

from PIL import Image

from mecanum_mpc import __version__
from mecanum_mpc.animation import animate
from mecanum_mpc.sweep import Case, simulate_case

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    runs = {c: simulate_case(Case(controller=c, duration=args.duration), keep_predictions=c == "mpc")
            for c in ("mpc", "pi")}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, results in (("track (the MPC, one robot)", runs["mpc"]), ("compare (two robots)", runs)):
            path = Path(tmp) / "run.gif"
            animate(results, path)
            with Image.open(path) as img:
                frames = img.n_frames
            rows.append((label, frames, path.stat().st_size))
    versions = ", ".join(f"{name} {metadata.version(name)}" for name in ("matplotlib", "pillow"))
    lines = [
        "# Size of the animated run",
        "",
        f"- date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC",
        f"- mecanum_mpc {__version__}, {versions}",
        f"- the default lemniscate run, {args.duration:g} s, as `mecanum-mpc track|compare --animate RUN.gif` writes it",
        "",
        "| animation | frames | size MB |",
        "|---|---|---|",
        *(f"| {label} | {frames} | {size / 1e6:.2f} |" for label, frames, size in rows),
        "",
    ]
    (RESULTS / "animation.md").write_text("\n".join(lines), encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

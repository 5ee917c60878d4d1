"""Plan a Baxter left-arm motion and write a self-contained HTML replay and PNG plots.

    python scripts/replay_example.py --out replay_out
    python scripts/replay_example.py --live          # also serve it on http://127.0.0.1:7000/static/

Needs the extras ``[viz]`` (meshcat) and ``[plot]`` (matplotlib).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

from planner.plan import plan
from planner.robot import Robot


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("replay_out"), help="output folder (default: replay_out)")
    parser.add_argument("--mode", choices=("default", "report"), default="default", help="planner step rule")
    parser.add_argument("--fps", type=float, default=30.0, help="animation frames per second (default 30)")
    parser.add_argument("--live", action="store_true", help="also show it in a live MeshCat viewer until Ctrl-C")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")

    from planner.plot import save_plots
    from planner.replay import save_html, show

    robot = Robot.from_example("baxter")
    q0 = np.clip(np.array([0.3, -0.5, -0.5, 1.2, 0.3, 0.8, 0.2]), robot.lower, robot.upper)
    q_goal = q0 + np.array([0.4, 0.3, 0.3, -0.4, 0.3, -0.3, 0.4])
    result = plan(robot, q0, robot.fk(q_goal), mode=args.mode)
    print(f"plan: {result.status} in {result.iterations} iterations; {result.message}")

    started = time.perf_counter()
    replay = save_html(result, robot, args.out / "replay.html", fps=args.fps)
    print(
        f"wrote {replay.path} ({replay.size_bytes / 1e6:.1f} MB, {replay.frames} frames, "
        f"{replay.meshes} meshes embedded once for {replay.mesh_uses} uses) in {time.perf_counter() - started:.1f} s"
    )
    for path in save_plots(result, robot, args.out):
        print(f"wrote {path}")
    if args.live:
        with show(result, robot, fps=args.fps) as viewer:
            print(f"MeshCat viewer: {viewer.url}  (Ctrl-C to stop)")
            try:
                viewer.wait()
            except KeyboardInterrupt:
                pass
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Benchmark: how long the ``planner`` command takes to start, against a bare Pinocchio script.

Each command runs as a whole new process (``subprocess.run``, output discarded), and its wall
time (``time.perf_counter`` around the process) is recorded. Every command runs once first to
warm the file cache, then the commands take turns ``--runs`` times (round-robin, so a change of
machine load hits them alike); the table shows medians and minima, and the ratio of each
median to the bare script's median from the same run.

Commands:
    * ``python -c pass`` — the interpreter alone (site, .pth files of the environment);
    * ``bare script`` — imports pinocchio and example_robot_data, builds Baxter's model with
      ``pin.buildModelFromUrdf`` and runs one forward kinematics (issue 12's reference);
    * ``planner plan`` — the README's main job (Baxter, left gripper, one goal, ``--out plan.json``);
    * ``planner --help``, ``planner robots``, ``planner info --robot baxter``;
    * with ``--baseline DIR``, the main job again with the planner of another checkout
      (``PYTHONPATH=DIR``), e.g. the code before a change.

The planner runs as ``python -m planner.cli`` (the console script does the same import), with
the ``planner`` package that this interpreter imports (set ``PYTHONPATH`` to pick a checkout).
Bytecode is cached (``PYTHONPYCACHEPREFIX`` in a temporary folder, filled by the warm-up run),
as an installed package has it, even where the environment sets ``PYTHONDONTWRITEBYTECODE``
(then every run would compile the planner's modules again: ``--as-is`` measures that).

``--geometry`` adds what a collision model of Baxter costs to build
(``pin.buildGeomFromUrdf(robot.full_model, urdf, COLLISION, package_dirs=...)``), measured in
``--runs`` new processes (medians): the first build in a process (what one ``planner plan``
would pay), a second one, and where the time goes: each distinct collision mesh file loaded
again alone with coal's mesh loader, slowest first.

Run ``python scripts/benchmark_startup.py --help``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

#: Issue 12's reference: import pinocchio and example_robot_data, build Baxter, one FK.
BARE_SCRIPT = """
from pathlib import Path
import pinocchio as pin
import example_robot_data as erd
loader = erd.ROBOTS["baxter"]
sub = f"{loader.path}/{loader.urdf_subpath}/{loader.urdf_filename}"
model = pin.buildModelFromUrdf(str(Path(erd.getModelPath(sub)) / sub))
data = model.createData()
pin.framesForwardKinematics(model, data, pin.neutral(model))
"""

#: The README's main job.
PLAN_ARGS = (
    "plan --robot baxter --tip left_gripper --q0 0,-0.55,0,0.75,0,1.26,0 "
    "--goal 0.7463,0.6413,-0.0374,0.0443,-0.5984,0.7993,0.0332 --out {out}"
)


def commands(out_dir: Path, baseline: Path | None = None) -> dict[str, tuple[list[str], dict[str, str]]]:
    """The commands to time, by label: (argv, extra environment variables)."""
    py = sys.executable
    planner = [py, "-m", "planner.cli"]
    plan = planner + PLAN_ARGS.format(out=out_dir / "plan.json").split()
    cmds = {
        "python -c pass": ([py, "-c", "pass"], {}),
        "bare script": ([py, "-c", BARE_SCRIPT], {}),
        "planner plan (README main job)": (plan, {}),
        "planner --help": (planner + ["--help"], {}),
        "planner robots": (planner + ["robots"], {}),
        "planner info --robot baxter": (planner + ["info", "--robot", "baxter"], {}),
    }
    if baseline is not None:
        cmds[f"planner plan, baseline {baseline}"] = (plan, {"PYTHONPATH": str(baseline)})
    return cmds


def child_environment(pycache: Path | None) -> dict[str, str]:
    """The commands' environment: with ``pycache``, bytecode is cached there (as after a pip install)."""
    env = dict(os.environ)
    if pycache is not None:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(pycache)
    return env


def run_once(argv: Sequence[str], env: dict[str, str], cwd: Path) -> float:
    """Wall time (s) of one whole process run in ``cwd``; raises if it fails.

    ``cwd`` should hold no ``planner`` package: ``python -m`` puts the working folder first on
    the path, ahead of ``PYTHONPATH``.
    """
    start = time.perf_counter()
    proc = subprocess.run(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=300, check=False, env=env, cwd=cwd
    )
    elapsed = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv[:4])} ... exited {proc.returncode}: {proc.stderr.decode()[-500:]}")
    return elapsed


def time_commands(
    cmds: dict[str, tuple[list[str], dict[str, str]]], runs: int, env: dict[str, str], cwd: Path
) -> dict[str, list[float]]:
    """Warm-up once each, then ``runs`` round-robin rounds; the wall times by label."""
    for argv, extra in cmds.values():
        run_once(argv, env | extra, cwd)
    times: dict[str, list[float]] = {label: [] for label in cmds}
    for _ in range(runs):
        for label, (argv, extra) in cmds.items():
            times[label].append(run_once(argv, env | extra, cwd))
    return times


#: Run in a new process: Baxter's collision model built twice (the first build pays the mesh
#: library's start-up, as the main job would), then each distinct mesh file loaded again alone.
GEOMETRY_SCRIPT = """
import json, os, time
import coal, numpy as np, pinocchio as pin
from planner import Robot
robot = Robot.from_example("baxter")
def build():
    start = time.perf_counter()
    geom = pin.buildGeomFromUrdf(robot.full_model, str(robot.urdf_path), pin.GeometryType.COLLISION,
                                 package_dirs=robot.package_dirs)
    return geom, time.perf_counter() - start
geom, first = build()
_, second = build()
kinds = {}
for g in geom.geometryObjects:
    kinds[type(g.geometry).__name__] = kinds.get(type(g.geometry).__name__, 0) + 1
meshes = sorted({(g.meshPath, tuple(g.meshScale)) for g in geom.geometryObjects if os.path.isfile(g.meshPath)})
loads = {}
for path, scale in meshes:
    start = time.perf_counter()
    mesh = coal.MeshLoader().load(path, np.array(scale))
    loads[path] = [time.perf_counter() - start, os.path.getsize(path), mesh.num_tris]
print(json.dumps({"first": first, "second": second, "n": geom.ngeoms, "kinds": kinds, "loads": loads}))
"""


def geometry_cost(runs: int) -> dict:
    """Baxter's collision model build in new processes: first and second build, and each mesh's load (medians)."""
    results = []
    for _ in range(runs):
        proc = subprocess.run([sys.executable, "-c", GEOMETRY_SCRIPT], capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise RuntimeError(f"geometry measurement failed: {proc.stderr[-500:]}")
        results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    loads = [
        {
            "mesh": path,
            "seconds": statistics.median(r["loads"][path][0] for r in results),
            "bytes": size,
            "triangles": tris,
        }
        for path, (_, size, tris) in results[0]["loads"].items()
    ]
    loads.sort(key=lambda row: -row["seconds"])
    return {
        "first_build_median_s": statistics.median(r["first"] for r in results),
        "second_build_median_s": statistics.median(r["second"] for r in results),
        "geometries": results[0]["n"],
        "geometry_kinds": results[0]["kinds"],
        "meshes": loads,
        "mesh_load_total_s": sum(row["seconds"] for row in loads),
    }


def machine() -> dict:
    """The machine line: CPU, cores, load, Python and library versions."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    import pinocchio as pin

    import planner

    return {
        "planner": str(Path(planner.__file__).parent),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "pinocchio": pin.__version__,
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=7, help="timed runs of each command (default 7)")
    parser.add_argument("--geometry", action="store_true", help="also measure Baxter's collision model build")
    parser.add_argument("--json", metavar="FILE", help="write the numbers as JSON")
    parser.add_argument(
        "--baseline", type=Path, metavar="DIR", help="also time the main job with the planner of this checkout"
    )
    parser.add_argument(
        "--as-is",
        action="store_true",
        help="keep this environment's bytecode settings (default: cache bytecode in a temporary folder, as an "
        "installed package has it, even where PYTHONDONTWRITEBYTECODE is set)",
    )
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error("--runs must be >= 1")
    if args.baseline is not None:
        args.baseline = args.baseline.resolve()
    before = machine()
    env_no_bytecode = bool(os.environ.get("PYTHONDONTWRITEBYTECODE"))
    with tempfile.TemporaryDirectory() as tmp:
        env = child_environment(None if args.as_is else Path(tmp) / "pycache")
        times = time_commands(commands(Path(tmp), args.baseline), args.runs, env, cwd=Path(tmp))
    after_load = os.getloadavg() if hasattr(os, "getloadavg") else None
    bare = statistics.median(times["bare script"])
    print(
        f"machine: {before['cpu']}, {before['cores']} cores, Python {before['python']}, pinocchio "
        f"{before['pinocchio']}; load average {_load(before['load_average'])} before, {_load(after_load)} after"
    )
    cache = (
        "as this environment has it"
        + (" (PYTHONDONTWRITEBYTECODE=1: every run compiles the modules without bytecode)" if env_no_bytecode else "")
        if args.as_is
        else "cached in a temporary folder (PYTHONPYCACHEPREFIX), as after a pip install"
    )
    print(f"wall time of whole processes, warm file cache, {args.runs} runs each (round-robin after one warm-up)")
    print(f"bytecode: {cache}; planner timed: {before['planner']}\n")
    rows = [("command", "median s", "min s", "max s", "median / bare")]
    for label, values in times.items():
        med = statistics.median(values)
        rows.append((label, f"{med:.3f}", f"{min(values):.3f}", f"{max(values):.3f}", f"{med / bare:.2f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for k, row in enumerate(rows):
        print("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths))))
        if k == 0:
            print("  ".join("-" * w for w in widths))
    plan = statistics.median(times["planner plan (README main job)"])
    print(f"\nplanner plan / bare script = {plan / bare:.2f} (target <= 2, stretch <= 1.5)")
    doc: dict = {
        "machine": before,
        "load_average_after": after_load,
        "runs": args.runs,
        "bytecode_cached": not args.as_is,
        "times_s": times,
    }
    if args.geometry:
        geo = geometry_cost(args.runs)
        doc["geometry"] = geo
        print(
            f"\nBaxter collision model (pin.buildGeomFromUrdf, COLLISION, {geo['geometries']} geometries "
            f"{geo['geometry_kinds']}), in a new process, median of {args.runs}: first build "
            f"{geo['first_build_median_s']:.3f} s ({geo['first_build_median_s'] / plan:.0%} of the main job's wall "
            f"time), second build {geo['second_build_median_s']:.3f} s"
        )
        print(f"its {len(geo['meshes'])} mesh files, each loaded again alone with coal.MeshLoader (median s):")
        for row in geo["meshes"]:
            print(
                f"  {row['seconds']:.4f} s  {row['bytes'] / 1e6:6.2f} MB  {row['triangles']:6d} triangles  "
                f"{Path(row['mesh']).name}"
            )
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2))
    return 0


def _load(value) -> str:
    return "n/a" if value is None else "/".join(f"{v:.2f}" for v in value)


if __name__ == "__main__":
    sys.exit(main())

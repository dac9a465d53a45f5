"""The strain scene on Vulkan (Mesa's lavapipe on this machine) before and after the threads layout.

Two measurements, JSON to benchmarks/out/vulkan/ (``--out``):

1. ``scene``: the whole scene, ``python -m taigran.scene strain --quiet --arch vulkan``, run from a
   copy of the ``--before`` revision (default ``main``: the register loop, a thread per system) and
   from this checkout (``engine.threads``: a thread per system and grain), interleaved, each round
   cold (an empty kernel cache) then warm (the cache the cold run filled). Recorded: the process wall
   time, the scene's own ``wall_s``, steps, grain-steps/s and engine from results.json; the cold
   compile is cold minus warm wall time of the same round.
2. ``engine``: steps/s of ``advance`` for B strips (B = 6, the scene's batch, and larger batches, the
   thousands of threads a GPU needs) in the register loop and the threads layout (and the threads
   layout's steps per launch), side by side in one child process on Vulkan, with each variant's first
   launch (compile) timed.

lavapipe is a CPU emulation of a GPU: its absolute speed says nothing about a GPU's, only which layout
gives a device enough threads. Every timing here runs under ``flock /tmp/taigran-bench.lock``::

    flock /tmp/taigran-bench.lock python benchmarks/vulkan_layouts.py            # ~5 min
    flock /tmp/taigran-bench.lock python benchmarks/vulkan_layouts.py --quick    # ~1 min
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from _common import provenance  # noqa: E402


def export_revision(rev: str, dest: Path) -> Path:
    """The package and scenes of git revision ``rev`` in ``dest`` (a tree to put on PYTHONPATH)."""
    dest.mkdir(parents=True, exist_ok=True)
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "pyproject.toml", "taigran", "scenes"],
                         capture_output=True, check=True).stdout  # fmt: skip
    subprocess.run(["tar", "-x", "-C", str(dest)], input=tar, check=True)
    return dest


def run_scene(tree: Path, cache: Path, out: Path, sets: list[str]) -> dict:
    """One run of the strain scene on Vulkan from ``tree`` with kernel cache ``cache``."""
    # Mesa keeps its own cache of compiled shaders: with it in the same folder, a cold run compiles all.
    env = dict(os.environ, PYTHONPATH=str(tree), TAIGRAN_CACHE_DIR=str(cache), TI_SKIP_VERSION_CHECK="ON",
               MESA_SHADER_CACHE_DIR=str(cache / "mesa"))  # fmt: skip
    cmd = [sys.executable, "-m", "taigran.scene", "strain", "--quiet", "--arch", "vulkan", "--force",
           "--out", str(out), "--set", "output.plot=false", *sets]  # fmt: skip
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(p.stderr[-2000:])
    res = json.loads((out / "results.json").read_text())
    keep = ("arch", "engine", "wall_s", "steps", "grain_steps_per_s", "settle_steps")
    return {"process_s": wall, **{k: res.get(k) for k in keep}, "F": res.get("F")}


def scene_rounds(before: str, rounds: int, sets: list[str], work: Path) -> dict:
    trees = {"before": export_revision(before, work / "before"), "after": ROOT}
    runs: dict[str, list] = {k: [] for k in trees}
    for r in range(rounds):
        for label, tree in trees.items():
            cache = work / f"cache-{label}-{r}"
            cold = run_scene(tree, cache, work / f"out-{label}", sets)
            warm = run_scene(tree, cache, work / f"out-{label}", sets)
            runs[label].append({"cold": cold, "warm": warm, "compile_s": cold["process_s"] - warm["process_s"]})
            print(f"round {r} {label:6s} {warm['engine']}: cold {cold['process_s']:.1f} s, warm "
                  f"{warm['process_s']:.1f} s (scene {warm['wall_s']:.1f} s), {warm['steps']} steps",
                  flush=True)  # fmt: skip
    best = {}
    for label, rs in runs.items():
        best[label] = {
            "warm_process_s": min(x["warm"]["process_s"] for x in rs),
            "cold_process_s": min(x["cold"]["process_s"] for x in rs),
            "cold_compile_s": min(x["compile_s"] for x in rs),
            "scene_wall_s": min(x["warm"]["wall_s"] for x in rs),
            "grain_steps_per_s": max(x["warm"]["grain_steps_per_s"] for x in rs),
            "engine": rs[0]["warm"]["engine"],
            "arch": rs[0]["warm"]["arch"],
            "settle_steps": rs[0]["warm"]["settle_steps"],
        }
    ratio = best["before"]["warm_process_s"] / best["after"]["warm_process_s"]
    return {"before_rev": before, "sets": sets, "rounds": runs, "best": best, "speedup_warm": ratio}


# Run in a child on Vulkan: the strips, each variant's first launch, then interleaved best-of timings.
ENGINE_CODE = r"""
import json, sys, time
import numpy as np
import taigran
from taigran import backend
backend.init(arch="vulkan")
from taigran.engine import Simulation
from taigran.engine.threads import ThreadsEngine
from taigran.protocols import strain_systems
batches, pers, steps, rounds = json.loads(sys.argv[1])
_, six = strain_systems(taigran.load_scene("strain"))
out = {"arch": backend.actual_arch(), "rows": []}
for B in batches:
    specs = [six[b % len(six)] for b in range(B)]
    variants = {"registers": lambda: Simulation(specs, dt=1e-2)}
    for per in pers:
        variants[f"threads/{per}"] = lambda per=per: ThreadsEngine(specs, dt=1e-2, steps_per_launch=per)
    sims, first = {}, {}
    for name, make in variants.items():
        t0 = time.perf_counter()
        sims[name] = make()
        sims[name].advance(8)
        sims[name].steps
        first[name] = time.perf_counter() - t0
    best = dict.fromkeys(sims, float("inf"))
    n = max(100, steps * 6 // B)
    for _ in range(rounds):
        for name, sim in sims.items():
            t0 = time.perf_counter()
            sim.advance(n)
            sim.steps  # waits for the device
            best[name] = min(best[name], time.perf_counter() - t0)
    for name in sims:
        row = {"B": B, "variant": name, "threads": B * (15 if name != "registers" else 1), "steps": n,
               "build_and_first_launch_s": first[name], "best_s": best[name], "steps_per_s": n / best[name],
               "grain_steps_per_s": n * B * 15 / best[name]}
        out["rows"].append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
print(json.dumps(out))
"""


def engine_rates(batches: list[int], pers: list[int], steps: int, rounds: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), TI_SKIP_VERSION_CHECK="ON")
    with tempfile.TemporaryDirectory() as cache:
        env["TAIGRAN_CACHE_DIR"] = cache  # cold: the first launch includes the compile (Taichi's and Mesa's)
        env["MESA_SHADER_CACHE_DIR"] = cache
        p = subprocess.run([sys.executable, "-c", ENGINE_CODE, json.dumps([batches, pers, steps, rounds])],
                           env=env, capture_output=True, text=True, timeout=3600)  # fmt: skip
    if p.returncode != 0:
        raise RuntimeError(p.stderr[-3000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", default="main", help="git revision of the 'before' run (default main)")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds of the scene runs")
    ap.add_argument("--quick", action="store_true", help="a short scene (2 strains, t_final = 30), small batches")
    ap.add_argument("--skip-scene", action="store_true", help="only the engine rates")
    ap.add_argument("--out", type=Path, default=HERE / "out" / "vulkan")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    sets = ["protocol.strains=[-3e-4,-2e-4]", "protocol.t_final=30"] if a.quick else []
    result = {"provenance": provenance(), "note": "lavapipe: a CPU emulation of a GPU; compare ratios only"}
    with tempfile.TemporaryDirectory() as work:
        if not a.skip_scene:
            result["scene"] = scene_rounds(a.before, 1 if a.quick else a.rounds, sets, Path(work))
            b = result["scene"]["best"]
            print(f"scene: before ({b['before']['engine']}) {b['before']['warm_process_s']:.1f} s warm, "
                  f"compile {b['before']['cold_compile_s']:.1f} s; after ({b['after']['engine']}) "
                  f"{b['after']['warm_process_s']:.1f} s warm, compile {b['after']['cold_compile_s']:.1f} s; "
                  f"{result['scene']['speedup_warm']:.2f}x", flush=True)  # fmt: skip
    batches, pers, steps = ([6, 64], [4], 500) if a.quick else ([6, 64, 256], [1, 2, 4, 8], 2000)
    result["engine"] = engine_rates(batches, pers, steps, rounds=3)
    name = "vulkan_layouts_quick.json" if a.quick else "vulkan_layouts.json"
    (a.out / name).write_text(json.dumps(result, indent=1))
    print(f"wrote {a.out / name}")


if __name__ == "__main__":
    main()

"""Strong scaling of the grains layout against LAMMPS: the same blocks on 1..n threads and on 1..n MPI ranks,
side by side in one run.

Each thread count is a worker process of its own (Taichi fixes its thread count when it starts) that builds
every block once and then times ``advance(steps)`` when the driver asks; LAMMPS (Debian's ``lmp`` under
``mpirun -np R``, the model of ``large_scaling.lammps_block``: granular hooke + tabulated binding, velocity
Verlet) runs once per round and rank count. A round times every (size, thread count) and every (size, rank
count) once, interleaved, so that the machine's load drifts over all of them alike; each one's cost is its
best over the rounds. taigran runs Gear-5 (the paper's integrator), LAMMPS velocity Verlet (its own).

Reported per size: ms per step and grain-steps/s of each; the speed-up of n threads over 1 and of n ranks over
1 (strong-scaling efficiency = speed-up / n); taigran's speed over LAMMPS at the same count of cores; and memory
per grain, taigran's Taichi fields (``engine.bytes_per_grain``, what the estimate uses) against the memory
LAMMPS reports (``Per MPI rank memory allocation``, avg x ranks).

    python benchmarks/thread_scaling.py                              # 1e4, 1e5, 1e6 grains, 1 and 2 cores
    python benchmarks/thread_scaling.py --cores 1 2 4 8 16 --sizes 100000 1000000   # a bigger machine
    python benchmarks/thread_scaling.py --quick                      # seconds: the suite's smoke test

Writes ``results.json`` and ``results.md`` to ``benchmarks/out/thread_scaling/`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import _common  # noqa: E402

DEFAULT_SIZES = (10_000, 100_000, 1_000_000)
QUICK_SIZES = (400,)
TARGET_S = 1.0  # seconds of stepping per timed call (at the slowest count)


def steps_for(n: int, quick: bool) -> int:
    """Steps per timed call: about TARGET_S on one core here (~90 ns a grain-step), at least 10."""
    if quick:
        return 10
    return max(10, min(2000, int(TARGET_S / (90e-9 * n))))


# ------------------------------------------------------------------ the taigran worker
def worker(threads: int, sizes: list[int], quick: bool) -> int:
    """Build every block on ``threads`` threads; then, per line ``k`` on stdin, time block k once and print
    one JSON line. The first line printed describes the blocks."""
    import taigran

    taigran.backend.init(arch="cpu", threads=threads)
    from large_scaling import build_large

    built = []
    for n in sizes:
        sim, lat, setup = build_large(n)
        built.append((sim, lat, steps_for(lat.n, quick)))
        sim.advance(steps_for(lat.n, quick))  # the first timed call's checks compiled too
        print(json.dumps({"n_grains": lat.n, "setup_s": setup, "bytes_per_grain": sim.bytes_per_grain,
                          "neighbours_per_grain": sim.n_pairs / lat.n}), flush=True)  # fmt: skip
    for line in sys.stdin:
        sim, lat, steps = built[int(line)]
        before = sim.rebuilds
        t0 = time.perf_counter()
        sim.advance(steps)
        wall = time.perf_counter() - t0
        status = sim.diagnostics().status[0]
        print(json.dumps({"s_per_step": wall / steps, "steps": steps, "rebuilds": sim.rebuilds - before,
                          "status": status}), flush=True)  # fmt: skip
    return 0


class Worker:
    def __init__(self, threads: int, sizes: list[int], quick: bool):
        cmd = [sys.executable, __file__, "--worker", str(threads), "--sizes", *map(str, sizes)]
        if quick:
            cmd.append("--quick")
        env = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
        self.threads = threads
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        self.blocks = [self._read() for _ in sizes]

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the {self.threads}-thread worker ended (exit {self.proc.wait()})")
        return json.loads(line)

    def time(self, k: int) -> dict:
        self.proc.stdin.write(f"{k}\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(60)


# ------------------------------------------------------------------ LAMMPS
def lammps(n: int, ranks: int, steps: int, workdir: Path, lmp: str) -> dict:
    """The block of about n grains in LAMMPS on ``ranks`` MPI ranks: ms per step from its Loop time and the
    memory it reports (per rank avg x ranks)."""
    from large_scaling import lammps_block

    lat = _common.block_lattice(n)
    launcher = ["mpirun", "-np", str(ranks), "--allow-run-as-root", "--oversubscribe"] if ranks > 1 else []
    return lammps_block(lat, steps, workdir / f"lammps_{lat.n}_{ranks}", lmp, launcher=launcher)


# ------------------------------------------------------------------ the run
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=int, nargs="*", help=f"grain counts (default {' '.join(map(str, DEFAULT_SIZES))})")
    p.add_argument("--cores", type=int, nargs="*", help="thread and rank counts (default: 1 and every core)")
    p.add_argument("--rounds", type=int, default=None, help="interleaved rounds (default 3; quick 1)")
    p.add_argument("--no-lammps", action="store_true", help="taigran only")
    p.add_argument("--quick", action="store_true", help="CI: one small block, one round (seconds)")
    p.add_argument("--out", type=Path, default=HERE / "out" / "thread_scaling")
    p.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    sizes = list(args.sizes or (QUICK_SIZES if args.quick else DEFAULT_SIZES))
    if args.worker is not None:
        return worker(args.worker, sizes, args.quick)
    cores = sorted(set(args.cores or (1, len(os.sched_getaffinity(0)))))
    rounds = args.rounds or (1 if args.quick else 3)
    lmp = None if args.no_lammps else shutil.which("lmp")
    if lmp is not None and shutil.which("mpirun") is None and max(cores) > 1:
        lmp = None
    if lmp is None and not args.no_lammps:
        print("thread_scaling: no lmp (or no mpirun) on the PATH: LAMMPS skipped", flush=True)
    t_start = time.perf_counter()
    load_before = os.getloadavg()[0]
    workers = [Worker(c, sizes, args.quick) for c in cores]
    blocks = workers[0].blocks
    best = {("taigran", c, k): math.inf for c in cores for k in range(len(sizes))}
    best.update({("lammps", c, k): math.inf for c in cores for k in range(len(sizes))} if lmp else {})
    extra: dict = {}
    for r in range(rounds):
        for k, blk in enumerate(blocks):
            steps = steps_for(blk["n_grains"], args.quick)
            for w in workers:
                got = w.time(k)
                best["taigran", w.threads, k] = min(best["taigran", w.threads, k], got["s_per_step"])
                extra["taigran", w.threads, k] = got
            if lmp:
                for c in cores:
                    got = lammps(sizes[k], c, steps, args.out, lmp)
                    best["lammps", c, k] = min(best["lammps", c, k], got["s_per_step"])
                    extra["lammps", c, k] = got
            line = ", ".join(f"{who} {c}: {best[who, c, k] * 1e3:.3f} ms" for (who, c, kk) in best if kk == k)
            print(f"round {r + 1}/{rounds}, N = {blk['n_grains']}: {line}", flush=True)
    for w in workers:
        w.close()
    rows = []
    for k, blk in enumerate(blocks):
        n = blk["n_grains"]
        row = {"n_grains": n, "steps": steps_for(n, args.quick), "neighbours_per_grain": blk["neighbours_per_grain"],
               "taigran_bytes_per_grain": blk["bytes_per_grain"], "taigran_setup_s": blk["setup_s"],
               "taigran_s_per_step": {c: best["taigran", c, k] for c in cores},
               "taigran_rebuilds": {c: extra["taigran", c, k]["rebuilds"] for c in cores},
               "taigran_status": {c: extra["taigran", c, k]["status"] for c in cores}}  # fmt: skip
        t1 = best["taigran", cores[0], k]
        row["taigran_speedup"] = {c: t1 / best["taigran", c, k] for c in cores}
        if lmp:
            row["lammps_s_per_step"] = {c: best["lammps", c, k] for c in cores}
            l1 = best["lammps", cores[0], k]
            row["lammps_speedup"] = {c: l1 / best["lammps", c, k] for c in cores}
            row["taigran_over_lammps"] = {c: best["lammps", c, k] / best["taigran", c, k] for c in cores}
            row["lammps_bytes_per_grain"] = {c: extra["lammps", c, k]["memory_mb"] * 1e6 / n for c in cores}
            row["lammps_neighbor_builds"] = {c: extra["lammps", c, k]["neighbor_builds"] for c in cores}
        rows.append(row)
    res = {"benchmark": "thread_scaling", "quick": args.quick, "cores": cores, "rounds": rounds, "rows": rows,
           "machine": _common.machine(), "provenance": _common.provenance(versions=False),
           "load_before": round(load_before, 2), "load_after": round(os.getloadavg()[0], 2),
           "wall_s": time.perf_counter() - t_start}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(res, indent=2, default=float) + "\n")
    md = markdown(res)
    (args.out / "results.md").write_text(md)
    print(md)
    return 0


def markdown(res: dict) -> str:
    cores = res["cores"]
    lines = [f"{res['machine']}; best of {res['rounds']} interleaved rounds; load average before/after "
             f"{res['load_before']} / {res['load_after']}; commit {res['provenance']['commit']}", "",
             "| grains | cores | taigran Gear-5 per step | speed-up (efficiency) | LAMMPS per step | speed-up "
             "(efficiency) | taigran / LAMMPS speed | bytes/grain taigran / LAMMPS |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for row in res["rows"]:
        for c in cores:
            s = row["taigran_speedup"][c]
            cells = [f"{row['n_grains']}", f"{c}", f"{row['taigran_s_per_step'][c] * 1e3:.3f} ms",
                     f"{s:.2f}x ({100 * s / c:.0f} %)"]  # fmt: skip
            if "lammps_s_per_step" in row:
                ls = row["lammps_speedup"][c]
                cells += [f"{row['lammps_s_per_step'][c] * 1e3:.3f} ms", f"{ls:.2f}x ({100 * ls / c:.0f} %)",
                          f"{row['taigran_over_lammps'][c]:.2f}x",
                          f"{row['taigran_bytes_per_grain']:.0f} / {row['lammps_bytes_per_grain'][c]:.0f}"]  # fmt: skip
            else:
                cells += ["", "", "", f"{row['taigran_bytes_per_grain']:.0f} / "]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())

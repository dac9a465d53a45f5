"""Speed of two git revisions of taigran side by side, in one run on this machine.

A refactor shows "no layout slower by more than 3 %" with one command: each revision's package
runs in a worker process of its own (``PYTHONPATH`` pointing at that revision's tree), both
workers build the same workloads from the same code (the worker half of this file and the
builders of ``_common.py``, from this tree whichever revision runs them; they use only the
public API that exists at ``ca3617a`` and after), compile and warm up, and the parent
then times them in interleaved rounds (base, head, head, base, base, head, ...: the revision
that goes first alternates), keeping the best wall time of each. Compile time is excluded, and
both revisions take the same number of steps per timed call (calibrated once, on the base).

Workloads (the paper's 15-grain strip ``000 10 100 10 000 00``, ends held in x, start at strain
-3e-4, dt = 1e-3, as in ``throughput.py``; blocks as in ``large_scaling.py``: all adhesive, ends
held, strain -1e-4, binding cut at 2.5 D):

* ``strip gear5 registers`` / ``strip verlet registers``: one strip, ``Simulation`` defaults
  (the register loop for <= 20 grains);
* ``strip gear5 fields`` / ``strip verlet fields``: the same with ``registers=False``;
* ``strip verlet events``: the same with ``events=True``, which only the ``registers`` kernel steps;
* ``batch256 gear5``: 256 strips in one Simulation;
* ``batch256 gear5 lanes``: the same with ``kernel="lanes"`` (8 systems a thread in SIMD lanes) where
  the revision has that kernel, its default layout where it does not (``Simulation`` without a
  ``kernel`` argument, or without that kernel): the row then times the lanes kernel against an older
  revision's own batch loop. The worker reports which one ran (``kernels`` in the JSON);
* ``large 1k gear5`` / ``large 10k gear5`` / ``large 100k gear5`` / ``large 100k verlet``: ``LargeSimulation`` on a
  ~1,000 / ~10,000 / ~100,000 grain block;
* ``fire batch256`` / ``fire large 1k``: ``Fire`` / ``LargeFire`` iterations with force_tol = 0, so
  every timed call does exactly its iterations (``run`` once to start, then ``advance(n)``: see
  ``_fire``); the first calls minimise, the later ones iterate at the minimum, the same work
  sequence for both revisions.

Every worker runs with one CPU thread by default (``--threads``): the two cores are shared, and one
thread leaves the other to the rest of the machine, which steadies the numbers.

    python benchmarks/compare_revisions.py --base ca3617a                # head = this working tree
    python benchmarks/compare_revisions.py --base main --head HEAD --out benchmarks/out/compare
    python benchmarks/compare_revisions.py --base /path/to/checkout      # a tree instead of a revision
    python benchmarks/compare_revisions.py --base ca3617a --quick        # seconds: fewer, shorter

The table gives head / base of the best wall time and of the best CPU time of the worker (one
thread, so CPU time is what the step cost while it ran, without the time other users' processes
held the core). ca3617a against itself on this 2-core machine shared with others' test runs
(load 5-7, 2026-12-16): CPU ratios 0.98-1.02 for the strip, batch and FIRE workloads, up to 1.06 on
the 1k block with one process a side (1.005 with ``--processes 2 --rounds 10``); wall ratios
0.88-1.43. Read a 3 % claim from the CPU column, with ``--processes 2`` where a block workload
is near the line, and rerun the same code against itself to see the noise of the day.

A revision is anything ``git rev-parse`` reads (checked out into a temporary worktree, removed at the
end) or the path of a checkout. ``--out DIR`` writes ``compare_revisions.json`` and ``.md`` there.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import _common  # noqa: E402  (imports nothing of taigran until a builder is called)

TAG = "@@compare "  # prefix of the worker's protocol lines on stdout (anything else there is ignored)

# name -> (unit, in --quick too). --quick runs each of the worker's paths once: the strip's MD, a batch and a
# block through their FIREs (each workload compiles in each worker, seconds apiece; the batch and block MD
# workloads build the same systems; tests/test_benchmarks.py lists the rows it expects).
WORKLOADS = {
    "strip gear5 registers": ("step", True),
    "strip verlet registers": ("step", False),
    "strip gear5 fields": ("step", False),
    "strip verlet fields": ("step", False),
    "strip verlet events": ("step", False),
    "batch256 gear5": ("step", False),
    "batch256 gear5 lanes": ("step", False),
    "large 1k gear5": ("step", False),
    "large 10k gear5": ("step", False),
    "large 100k gear5": ("step", False),
    "large 100k verlet": ("step", False),
    "fire batch256": ("iteration", True),
    "fire large 1k": ("iteration", True),
}


# ================================================================== worker (runs in each revision)
def _strip():
    return _common.strip_spec()


def _block(n: int):
    return _common.block_spec(_common.block_lattice(n))


FIRE_DT_START = 1e-2  # the strain protocol's FIRE at dt = 1e-3: min(10 dt, t_c / 10)
FIRE_DT_MAX = 0.0314  # t_c / 10 for the paper's model (contact time 0.3145527)


def _md(sim):
    return sim.advance


def _fire(fire):
    """FIRE iterations with no convergence test (force_tol = 0), so each call does exactly n.

    ``run(max_iter, force_tol)`` ends with ``finish()`` (a restart of the engine's integrator,
    ~0.1 s for 256 strips), which would swamp the iterations; it runs once here, and the timed
    calls go through the driver's stepping interface (``set_step_cap``, ``advance``), which
    FIRE has had since ``ca3617a``."""
    fire.run(8, force_tol=0.0)
    if not hasattr(fire, "advance"):
        return lambda n: fire.run(int(fire.iterations.max()) + n, force_tol=0.0)
    fire.set_step_cap(2**62)
    return fire.advance


KERNEL_USED: dict[str, str] = {}  # workload -> the batch kernel it runs ("default" where the revision has no choice)


def _lanes_batch(taigran, specs):
    """A Simulation with the lanes kernel where the revision has it, else the revision's default."""
    try:
        sim = taigran.Simulation(specs, dt=1e-3, scheme="gear5", kernel="lanes")
        sim.advance(1)  # a revision that names the kernel but lacks its module fails here
    except (TypeError, ImportError, ModuleNotFoundError, taigran.InputError):
        return taigran.Simulation(specs, dt=1e-3, scheme="gear5"), "default"
    return sim, "lanes"


def build(name: str):
    """The workload's timed call ``run(n)`` (n steps or iterations)."""
    import taigran

    KERNEL_USED[name] = "default"

    if name == "strip verlet events":
        sim = taigran.Simulation([_strip()], dt=1e-3, scheme="verlet", events=True)
        KERNEL_USED[name] = getattr(sim, "kernel", "") or "default"
        return _md(sim)
    if name.startswith("strip"):
        _, scheme, loop = name.split()
        sim = taigran.Simulation([_strip()], dt=1e-3, scheme=scheme, registers=None if loop == "registers" else False)
        KERNEL_USED[name] = getattr(sim, "kernel", "") or "default"  # the layout's own choice (pairs since 2026-12-17)
        return _md(sim)
    if name == "batch256 gear5":
        sim = taigran.Simulation([_strip()] * 256, dt=1e-3, scheme="gear5")
        KERNEL_USED[name] = getattr(sim, "kernel", "") or "default"
        return _md(sim)
    if name == "batch256 gear5 lanes":
        sim, KERNEL_USED[name] = _lanes_batch(taigran, [_strip()] * 256)
        return _md(sim)
    if name.startswith("large"):
        _, size, scheme = name.split()
        n = {"1k": 1000, "10k": 10000, "100k": 100000}[size]
        return _md(taigran.LargeSimulation([_block(n)], dt=1e-3, scheme=scheme, cutoff=2.5, energy_guard=None))
    if name == "fire batch256":
        fire_modules = ("taigran", "taigran.minimize", "taigran.engine.fire", "taigran.engine")
        (Fire,) = _common.find_names(("Fire",), fire_modules)
        sim = taigran.Simulation([_strip()] * 256, dt=1e-3, scheme="gear5")
        return _fire(Fire(sim, dt_start=FIRE_DT_START, dt_max=FIRE_DT_MAX))
    if name == "fire large 1k":
        sim = taigran.LargeSimulation([_block(1000)], dt=1e-3, scheme="gear5", cutoff=2.5, energy_guard=None)
        return _fire(taigran.LargeFire(sim, dt_start=FIRE_DT_START, dt_max=FIRE_DT_MAX))
    raise KeyError(name)


def _say(**msg) -> None:
    sys.__stdout__.write(TAG + json.dumps(msg) + "\n")
    sys.__stdout__.flush()


def timed(run, n: int) -> tuple[float, float]:
    c0, t0 = time.process_time(), time.perf_counter()
    run(n)
    return time.perf_counter() - t0, time.process_time() - c0


def worker(names: list[str], threads: int) -> int:
    """Build and warm every workload, say ready, then answer the parent's commands (one JSON a line)."""
    sys.stdout = sys.stderr  # nothing but the protocol on the real stdout
    import taigran

    taigran.backend.init(threads=threads)
    runs, setup = {}, {}
    for name in names:
        t0 = time.perf_counter()
        runs[name] = build(name)
        runs[name](4)  # compile (or load) every kernel the timed calls use
        runs[name](4)
        setup[name] = time.perf_counter() - t0
    _say(
        ready=True,
        taigran_file=taigran.__file__,
        versions=taigran.backend.versions(),
        threads=taigran.backend.cpu_threads(),
        setup_s=setup,
        kernels=KERNEL_USED,
    )
    for line in sys.stdin:
        cmd = json.loads(line)
        if cmd["cmd"] == "quit":
            break
        run = runs[cmd["name"]]
        if cmd["cmd"] == "calibrate":
            n = 4
            while True:
                wall, _ = timed(run, n)
                if wall >= cmd["target_s"] / 4 or n >= 10**7:
                    break
                n *= 4
            _say(n=max(1, int(n * cmd["target_s"] / max(wall, 1e-9))))
        elif cmd["cmd"] == "time":
            wall, cpu = timed(run, cmd["n"])
            _say(wall_s=wall, cpu_s=cpu)
    taigran.backend.shutdown()
    return 0


# ================================================================== parent (revision-neutral: no taigran import)
def git(*args, cwd=ROOT) -> str:
    """git's stdout; a failure stops the comparison (a revision that does not resolve, a worktree not made)."""
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True).stdout.strip()


class Revision:
    """A tree of the package: a given checkout, or a temporary worktree of a revision."""

    def __init__(self, spec: str | None, label: str, tmp: Path):
        self.label, self.temporary = label, False
        if spec is None:
            self.path, self.spec = ROOT, "working tree"
        elif (Path(spec) / "taigran" / "__init__.py").is_file():
            self.path, self.spec = Path(spec).resolve(), spec
        else:
            commit = git("rev-parse", "--verify", f"{spec}^{{commit}}")
            self.path, self.spec, self.temporary = tmp / label, spec, True
            git("worktree", "add", "--detach", str(self.path), commit)
        self.commit = git("rev-parse", "--short", "HEAD", cwd=self.path)
        self.dirty = [ln[3:] for ln in git("status", "--porcelain", "taigran", cwd=self.path).splitlines()]

    def remove(self) -> None:
        if self.temporary:
            subprocess.run(["git", "worktree", "remove", "--force", str(self.path)], cwd=ROOT, capture_output=True)

    def describe(self) -> dict:
        return {"spec": self.spec, "path": str(self.path), "commit": self.commit, "dirty": self.dirty}


class Worker:
    def __init__(self, rev: Revision, names: list[str], threads: int, log: Path):
        env = dict(os.environ, PYTHONPATH=str(rev.path))
        env.setdefault("TAIGRAN_CACHE_DIR", str(Path(tempfile.gettempdir()) / "taigran-compare-ticache"))
        self.rev = rev
        self.log = log
        self._err = open(self.log, "w")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(names), "--threads", str(threads)],
            cwd=tempfile.gettempdir(),  # not a tree with a taigran/ in it
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._err,
            text=True,
        )
        self.info: dict = {}

    def wait_ready(self) -> None:
        self.info = self.read()
        want = (self.rev.path / "taigran" / "__init__.py").resolve()
        if Path(self.info["taigran_file"]).resolve() != want:
            raise RuntimeError(f"{self.rev.label} worker imported {self.info['taigran_file']}, not {want}")

    def read(self) -> dict:
        for line in self.proc.stdout:
            if line.startswith(TAG):
                return json.loads(line[len(TAG) :])
        tail = self.log.read_text()[-3000:] if self.log.exists() else ""
        raise RuntimeError(f"{self.rev.label} worker ({self.rev.spec}) stopped (exit {self.proc.wait()}):\n{tail}")

    def ask(self, **cmd) -> dict:
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()
        return self.read()

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write('{"cmd": "quit"}\n')
                self.proc.stdin.close()
                self.proc.wait(timeout=60)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
        self._err.close()


def compare(workers: dict[str, list[Worker]], names: list[str], rounds: int, target_s: float, log) -> list[dict]:
    """Per workload: steps calibrated on the base, then ``rounds`` rounds, each timing both sides once
    (the first side alternating; with several processes a side, round r runs on process r mod P)."""
    rows = []
    for name in names:
        n = workers["base"][0].ask(cmd="calibrate", name=name, target_s=target_s)["n"]
        walls = {k: [] for k in workers}
        cpus = {k: [] for k in workers}
        for r in range(rounds):
            for k in ("base", "head") if r % 2 == 0 else ("head", "base"):
                t = workers[k][r % len(workers[k])].ask(cmd="time", name=name, n=n)
                walls[k].append(t["wall_s"])
                cpus[k].append(t["cpu_s"])
        base, head = min(walls["base"]) / n, min(walls["head"]) / n
        base_cpu, head_cpu = min(cpus["base"]) / n, min(cpus["head"]) / n
        per_round = [h / b for b, h in zip(walls["base"], walls["head"], strict=True)]
        per_round_cpu = [h / max(b, 1e-12) for b, h in zip(cpus["base"], cpus["head"], strict=True)]
        row = {
            "workload": name,
            "unit": WORKLOADS[name][0],
            "n": n,
            "base_s": base,
            "head_s": head,
            "ratio": head / base,
            # CPU time of the worker process (one thread): what it cost while it ran, without the time
            # other users' processes took the core; the steadier measure on a shared machine
            "base_cpu_s": base_cpu,
            "head_cpu_s": head_cpu,
            "cpu_ratio": head_cpu / max(base_cpu, 1e-15),
            "round_ratio_median": statistics.median(per_round),
            "round_ratio_min": min(per_round),
            "round_ratio_max": max(per_round),
            "round_cpu_ratio_median": statistics.median(per_round_cpu),
            "round_cpu_ratio_min": min(per_round_cpu),
            "round_cpu_ratio_max": max(per_round_cpu),
            # best per process of a side (round r ran on process r mod P): the spread is the layout effect
            "best_by_process": {
                k: [min(walls[k][i :: len(ws)]) / n for i in range(min(len(ws), rounds))] for k, ws in workers.items()
            },
            "base_walls": walls["base"],
            "head_walls": walls["head"],
            "base_cpus": cpus["base"],
            "head_cpus": cpus["head"],
        }
        log(
            f"{name:24s} {n:8d} x {row['unit']:9s} base {base * 1e6:10.3f} us  head {head * 1e6:10.3f} us  "
            f"head/base {row['ratio']:.4f} wall, {row['cpu_ratio']:.4f} CPU"
        )
        rows.append(row)
    return rows


def markdown(res: dict) -> str:
    b, h = res["base"], res["head"]
    lines = [
        f"### taigran speed, head against base: {res['date']}, {res['machine']}, {res['threads']} thread(s), "
        f"best of {res['rounds']} interleaved rounds of ~{res['target_s']:g} s, {res['processes']} process(es) a side",
        "",
        f"base: `{b['spec']}` ({b['commit']}{', dirty' if b['dirty'] else ''}); "
        f"head: `{h['spec']}` ({h['commit']}{', dirty' if h['dirty'] else ''}); load {res['load_before']:.2f} "
        f"before, {res['load_after']:.2f} after",
        "",
        "Best of the rounds per side; wall time, and the worker's CPU time (one thread: what the step cost while"
        " it ran, without the time other users took the core). Per round: head / base of the round's pair.",
        "",
        "| workload | per | base (us) | head (us) | head / base, wall | head / base, CPU "
        "| per round, wall: median (min .. max) | per round, CPU: median (min .. max) |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res["rows"]:
        lines.append(
            f"| {r['workload']} | {r['unit']} | {r['base_s'] * 1e6:.4g} | {r['head_s'] * 1e6:.4g} | "
            f"**{r['ratio']:.3f}** | **{r['cpu_ratio']:.3f}** | {r['round_ratio_median']:.3f} "
            f"({r['round_ratio_min']:.3f} .. {r['round_ratio_max']:.3f}) | {r['round_cpu_ratio_median']:.3f} "
            f"({r['round_cpu_ratio_min']:.3f} .. {r['round_cpu_ratio_max']:.3f}) |"
        )
    for side in ("base", "head"):
        ran = {w: k for w, k in res[side].get("kernels", {}).items() if k != "default"}
        if ran:
            lines += ["", f"{side} ran " + ", ".join(f"`{w}` with kernel={k}" for w, k in ran.items()) + "."]
    worst = max(res["rows"], key=lambda r: r["ratio"])
    worst_cpu = max(res["rows"], key=lambda r: r["cpu_ratio"])
    lines += [
        "",
        f"Slowest relative to base: wall {worst['workload']} ({worst['ratio']:.3f}); "
        f"CPU {worst_cpu['workload']} ({worst_cpu['cpu_ratio']:.3f}).",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=False, help="revision (git rev-parse) or path of a checkout")
    ap.add_argument("--head", default=None, help="revision or path (default: this working tree)")
    ap.add_argument("--quick", action="store_true", help="seconds: three workloads, 3 rounds of ~0.05 s")
    ap.add_argument("--rounds", type=int, default=None, help="interleaved rounds (default 7; quick 3)")
    ap.add_argument("--target", type=float, default=None, help="seconds per timed call (default 0.4; quick 0.05)")
    ap.add_argument("--threads", type=int, default=1, help="CPU threads per worker (default 1)")
    ap.add_argument(
        "--processes",
        type=int,
        default=1,
        help="worker processes per revision, taking the rounds in turn (default 1): a process's memory layout "
        "can make it a few %% faster or slower than another running the same code; several average that out",
    )
    ap.add_argument("--only", nargs="*", help="workloads to run (default all; names as in the table)")
    ap.add_argument("--out", type=Path, default=None, help="write compare_revisions.json and .md in this folder")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker is not None:
        return worker(json.loads(args.worker), args.threads)
    if args.base is None:
        ap.error("--base is required")
    names = args.only or [n for n, (_, quick) in WORKLOADS.items() if quick or not args.quick]
    unknown = [n for n in names if n not in WORKLOADS]
    if unknown:
        ap.error(f"unknown workloads {unknown}; known: {list(WORKLOADS)}")
    rounds = args.rounds or (3 if args.quick else 7)
    target_s = args.target or (0.05 if args.quick else 0.4)

    def log(msg):
        print(msg, flush=True)

    t_start = time.perf_counter()
    load_before = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="taigran-compare-"))
    revs, workers = {}, {}
    try:
        revs["base"] = Revision(args.base, "base", tmp)
        revs["head"] = Revision(args.head, "head", tmp)
        t0 = time.perf_counter()
        for k, rev in revs.items():  # all start (compile, warm up) at once; none is timed yet
            workers[k] = [Worker(rev, names, args.threads, tmp / f"{k}{i}.log") for i in range(args.processes)]
        for k, ws in workers.items():
            for w in ws:
                w.wait_ready()
            rev = revs[k]
            log(f"{k}: {rev.spec} ({rev.commit}) at {rev.path}: ready after {time.perf_counter() - t0:.1f} s")
        rows = compare(workers, names, rounds, target_s, log)
    finally:
        for ws in workers.values():
            for w in ws:
                w.close()
        for rev in revs.values():
            rev.remove()
        shutil.rmtree(tmp, ignore_errors=True)
    res = {
        "benchmark": "compare_revisions",
        **_common.provenance(versions=False),  # of the tree this script ran from; each side's below
        "quick": args.quick,
        "rounds": rounds,
        "target_s": target_s,
        "threads": args.threads,
        "processes": args.processes,
        **{k: {**revs[k].describe(), "versions": workers[k][0].info["versions"],
               "setup_s": [w.info["setup_s"] for w in workers[k]],
               "kernels": workers[k][0].info.get("kernels", {})} for k in ("base", "head")},
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
        "wall_s": time.perf_counter() - t_start,
        "rows": rows,
    }  # fmt: skip
    md = markdown(res)
    print()
    print(md)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "compare_revisions.json").write_text(json.dumps(res, indent=1) + "\n")
        (args.out / "compare_revisions.md").write_text(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

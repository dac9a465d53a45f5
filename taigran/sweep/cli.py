"""Command line: ``python -m taigran.sweep SCENE --grid key=[v1,v2,...] [options]``.

Exit status: 0 every point complete, 1 some point failed (its task failed every try), 2 bad input
(a one-line message before any work), 3 some point's simulation diverged (complete, its numbers
null, as python -m taigran.scene; a rerun does not run it again), 130 interrupted by Ctrl-C or
SIGTERM (the workers stopped, the finished points kept: rerun the same command to finish).
"""

from __future__ import annotations

import argparse
import signal
import sys
import traceback
import warnings

from .. import interrupts
from ..backend import available_cores, shutdown
from ..errors import InputError
from ..scene import _one_line_warning
from .driver import SweepInterrupted, run_sweep
from .points import SweepSpec, add_grid, find_sweep_file, is_sweep_file, parse_grid, read_sweep_file
from .table import format_summary

EPILOG = """\
examples:
  python -m taigran.sweep collide --grid model.k_r=[40,50,60] --grid model.k_v=[0.2,0.5]
  python -m taigran.sweep strain --grid model.k1=[1e-2,2e-2] --set protocol.settle=fire --workers 2
  python -m taigran.sweep table1 --split --workers 0            # each configuration its own point, here
  python -m taigran.sweep placements_25 --limit 512   # a shipped sweep file (sweeps/); its first 512 points
  python -m taigran.sweep strain --grid model.k_r=[40,60] --scheduler tcp://host:8786

Each point's results go to ROOT/<id>/, <id> a hash of its resolved scene; a point whose folder
holds a complete results.json is skipped (a diverged point too: that it diverged is its result),
so rerunning a stopped sweep runs only the rest. Ctrl-C or SIGTERM stops the sweep and its
workers, keeps the finished points and exits 130: rerun the same command to finish.
ROOT/sweep.csv has one row per point, rewritten as tasks finish; ROOT/summary.csv has Y1 per C.
Exit status: 0 done, 1 some point failed, 2 bad input, 3 some point diverged, 130 interrupted.
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m taigran.sweep", description="Run a taigran scene over grids of values.",
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("scene", metavar="SCENE", nargs="?", help="a shipped scene or sweep, a scene file or a sweep file")
    p.add_argument("--grid", metavar="KEY=[V,...]", action="append", default=[],
                   help="a field and its values (a TOML list, or one value: an axis of one point); repeat it, "
                        "each key once: the points are the product")  # fmt: skip
    p.add_argument("--set", metavar="KEY=VALUE", nargs="+", action="extend", default=[], dest="overrides",
                   help="override a field for every point (as in python -m taigran.scene)")  # fmt: skip
    p.add_argument("--split", action="store_true",
                   help="each configuration (x k1/k2 ratio) the scene enumerates is its own point")  # fmt: skip
    p.add_argument("--batch", type=int, metavar="N", help="points per task (default: ~4 tasks per worker, <= 256)")
    p.add_argument("--out", metavar="ROOT", help="the sweep's folder (default: runs/sweep-SCENE)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="LocalCluster worker processes (default: the cores here); 0: run in this process")  # fmt: skip
    p.add_argument("--scheduler", metavar="ADDR", help="a running Dask scheduler (tcp://host:8786)")
    p.add_argument("--scheduler-file", metavar="F", help="a running Dask scheduler's scheduler file")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="seconds to reach the scheduler (10)")
    p.add_argument("--limit", type=int, metavar="N", help="only the first N points (to time a slice)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--debug", action="store_true", help="show Python tracebacks")
    return p


def spec_from_args(args) -> SweepSpec:
    """The sweep file's spec (if SCENE is one) with the command line's grids and overrides on top."""
    name = find_sweep_file(args.scene)
    spec = read_sweep_file(name) if is_sweep_file(name) else SweepSpec(scene=name)
    given: dict[str, list] = {}
    for text in args.grid:
        key, values = parse_grid(text)
        add_grid(given, key, values, f"--grid {key}", "the command line")
    spec.grid.update(given)  # on top of a sweep file's grid: a --grid replaces the file's axis of that key
    from ..config import parse_override

    for text in args.overrides:
        key, value = parse_override(text)
        spec.set[key] = value
    spec.split = spec.split or args.split
    if args.batch is not None:
        if args.batch < 1:
            raise InputError("--batch", args.batch, "a number of points >= 1")
        spec.batch = args.batch
    return spec


def check_options(args) -> None:
    if args.workers is not None and args.workers < 0:
        raise InputError("--workers", args.workers, "0 (in this process) or a number of worker processes")
    if args.scheduler and args.scheduler_file:
        raise InputError("--scheduler", args.scheduler, "given alone: not with --scheduler-file")
    if (args.scheduler or args.scheduler_file) and args.workers:
        raise InputError("--workers", args.workers, "unset with --scheduler: the cluster has its own workers")
    if args.limit is not None and args.limit < 1:
        raise InputError("--limit", args.limit, "a number of points >= 1")


def main(argv: list[str] | None = None) -> int:
    with warnings.catch_warnings():
        warnings.showwarning = _one_line_warning
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _scene_after_set(args)
    if not args.scene:
        parser.print_usage(sys.stderr)
        print("error: SCENE is required", file=sys.stderr)
        return 2
    try:
        check_options(args)
        spec = spec_from_args(args)
        workers = available_cores() if args.workers is None else args.workers
        outcome = run_sweep(spec, args.out, workers, args.scheduler, args.scheduler_file, args.timeout,
                            quiet=args.quiet, limit=args.limit)  # fmt: skip
    except InputError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"taigran: error: {exc}", file=sys.stderr)
        return 2
    except SweepInterrupted as exc:  # Ctrl-C or SIGTERM: the workers stopped, the finished points kept
        print(f"\ntaigran: interrupted: {exc.complete:,} of {exc.points:,} points complete in {exc.root}/; "
              "rerun the same command to finish", file=sys.stderr)  # fmt: skip
        return 130
    except KeyboardInterrupt:  # before the sweep owned the signals (reading the scene, say): nothing ran
        print("\ntaigran: interrupted before any point ran; rerun the same command to finish", file=sys.stderr)
        return 130
    if outcome.summary:
        print(format_summary(outcome.summary))
    failed, diverged = len(outcome.failed), len(outcome.diverged)
    print(f"{outcome.points:,} points: {outcome.ran:,} run now, {outcome.skipped:,} complete already"
          f"{f', {failed:,} FAILED' if failed else ''}{f', {diverged:,} diverged' if diverged else ''}; "
          f"{outcome.wall_s:.1f} s; {outcome.root}/sweep.csv")  # fmt: skip
    for pid, why in list(outcome.failed.items())[:5]:
        print(f"  failed: {pid}: {why}", file=sys.stderr)
    if diverged:
        shown = ", ".join(outcome.diverged[:5]) + (" ..." if diverged > 5 else "")
        print(f"taigran: {diverged} point(s) diverged (status 'diverged' in sweep.csv): {shown}", file=sys.stderr)
    return 1 if failed else 3 if diverged else 0


def _scene_after_set(args) -> None:
    """``--set k=v SCENE``: --set takes every word after it; the one word without '=' is SCENE."""
    words = [k for k, o in enumerate(args.overrides) if "=" not in o]
    if not args.scene and len(words) == 1:
        args.scene = args.overrides.pop(words[0])


def main_and_release() -> int:
    """The command: Ctrl-C and SIGTERM only request a stop from its start (the sweep stops at its next
    check) to its end; after a stop, more of them are ignored while the process exits (a third
    Ctrl-C must not turn exit 130 into a KeyboardInterrupt at shutdown)."""
    code = 1
    try:
        with interrupts.deferred():
            code = main()
    finally:
        if code == 130:
            for name in ("SIGINT", "SIGTERM"):
                if hasattr(signal, name):
                    signal.signal(getattr(signal, name), signal.SIG_IGN)
        shutdown()
    return code

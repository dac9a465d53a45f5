"""Command line: ``python -m taigran.scene NAME [options]``.

Exit status: 0 done, 2 bad input (message, no traceback), 3 the simulation
diverged, 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings

# The first import of the package (taigran.backend) holds SIGINT and SIGTERM for the command line
# while Taichi and NumPy load (taigran.interrupts.hold_early_if_cli); main() acts on a stop that came.
import taigran
from taigran import estimate, interrupts
from taigran.observers.frames import add_render_arguments, finish_observers, observers_from_args
from taigran.observers.trajectory import add_trajectory_arguments, trajectory_from_args

EPILOG = """\
examples:
  python -m taigran.scene strain
  python -m taigran.scene strain --set assembly.config="000 10 100 10 000 00"
  python -m taigran.scene strain --set protocol.strains=[0,5e-5,1e-4] protocol.settle=fire
  python -m taigran.scene collide --set integrator.scheme=verlet integrator.dt=1e-4
  python -m taigran.scene collide --set integrator.scheme=verlet integrator.events=true
  python -m taigran.scene --set 'model={k_r=60, k_v=0.2}' block

Any scene field can be overridden by its dotted name (section.field=value); the
value is read as TOML (numbers, strings, lists, true/false) and a bare word as
a string. A table merges into the section it names: model={k_r=60} changes
model.k_r and keeps the scene's other model fields. NAME may come before or
after the options. Outputs go to --out DIR (default: a new folder under runs/):
results.json always; f_of_l.csv and f_of_l.png for the strain protocol. The folder
is checked and locked before any work (a second run into it is refused); the files
a run wrote are listed in DIR/.taigran-manifest.json, and --force removes those
files (only those) before the new run writes. If the folder cannot be written at
the end, the results go to $TAIGRAN_RESCUE_DIR, else ~/.cache/taigran/rescued/,
else the system temp folder, and the message says where.

Ctrl-C or SIGTERM stops a run within about a second once it is stepping (a first
compile can take a few seconds more): finished results and a checkpoint are
written (exit 130); --resume DIR continues it. One before that (while it starts)
stops it at once, with nothing written (exit 130). A run also writes a checkpoint every
output.checkpoint_every (default "10min"; N for every N steps, "off" for none), so a
run killed without warning resumes from the last one. DIR/scene.toml is the run's
resolved scene: python -m taigran.scene DIR/scene.toml reruns it. A run estimated at
more than a minute of stepping says so first, with what would shorten it, and so
does a checkpoint interval shorter than a checkpoint's own cost allows. A batch this
machine's memory cannot hold is refused before any work (exit 2), with the estimate.
scene.name names the run's folder under runs/: a folder name, not a path.

integrator.dt is checked against the contact's time scale (omega = sqrt(2 k_r / m)):
above the scheme's measured stability limit the run is refused (exit 2), above
omega dt = 0.1 it warns; integrator.dt_check = "warn" or "off" changes that.
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m taigran.scene",
        description="Run a taigran scene. NAME is a shipped scene ("
        + ", ".join(taigran.scene_names())
        + ") or a path to a .toml file.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", metavar="NAME", nargs="?", help="scene name or path to a scene file")
    p.add_argument("--out", metavar="DIR", help="output folder (default: runs/NAME-DATE-TIME)")
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        nargs="+",
        action="extend",
        default=[],
        dest="overrides",
        help="override scene fields by dotted name, e.g. integrator.dt=1e-4 (repeatable)",
    )
    p.add_argument(
        "--arch",
        choices=["cpu", "cuda", "vulkan", "auto"],
        help="same as --set backend.arch=... (auto: CUDA where a working CUDA device is found, else the CPU)",
    )
    p.add_argument("--precision", choices=["f64", "f32"], help="same as --set backend.precision=...")
    p.add_argument("--threads", type=int, metavar="N", help="CPU threads (default: all cores)")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace an earlier run's outputs in --out (only the files its manifest lists)",
    )
    p.add_argument(
        "--resume",
        metavar="DIR",
        help="continue an interrupted or killed run from DIR's checkpoint (Ctrl-C, SIGTERM and "
        "output.checkpoint_every write one); NAME not needed",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list the shipped scenes with their descriptions and exit")
    p.add_argument("--debug", action="store_true", help="show Python tracebacks")
    add_render_arguments(p)
    add_trajectory_arguments(p)
    return p


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"taigran: warning: {message}", file=sys.stderr)


EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE: what a shell shows for a program whose reader went away


def main(argv: list[str] | None = None) -> int:
    try:
        if interrupts.release_early():  # Ctrl-C or SIGTERM while the package was being imported
            raise KeyboardInterrupt
        with warnings.catch_warnings():
            warnings.simplefilter("default", taigran.TimeStepWarning)
            warnings.simplefilter("default", ThreadsWarning)
            warnings.showwarning = _one_line_warning
            code = _main(argv)
        sys.stdout.flush()  # here, not at exit: a reader that went away is then handled below
        return code
    except KeyboardInterrupt:  # before or after a run (the run's own stop is reported in _main)
        print("\ntaigran: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # stdout's reader went away (taigran --list | head -3): stop quietly. Python would flush stdout
        # again at exit and fail again, so stdout now writes to /dev/null.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list:
        descriptions = taigran.config.scene_descriptions()
        if not descriptions:
            print(f"taigran: error: no scenes found in {taigran.config.scene_dir()} (this installation lacks "
                  "its package data taigran/scenes/*.toml; reinstall it)", file=sys.stderr)  # fmt: skip
            return 1
        width = max((len(n) for n in descriptions), default=0)
        for name, text in descriptions.items():
            print(f"{name:<{width}}  {text}".rstrip())
        return 0
    _name_after_set(args)
    if not args.name and not args.resume:
        parser.print_usage(sys.stderr)
        print("error: NAME is required (see --list)", file=sys.stderr)
        return 2
    overrides = list(args.overrides)
    for flag in ("arch", "precision", "threads"):
        if getattr(args, flag) is not None:
            overrides.append(f"backend.{flag}={getattr(args, flag)!r}".replace("'", '"'))
    try:
        if args.resume and (args.name or overrides):
            raise taigran.InputError("--resume", args.resume, "alone: the scene and its overrides come from DIR")
        scene = None if args.resume else taigran.load_scene(args.name, overrides)
        if scene is not None:
            estimate.check_memory(scene)  # before any work: a batch the memory cannot hold dies late otherwise
            _warn_threads(scene.backend.threads)
        observers = [] if args.quiet else [taigran.Attached(taigran.ProgressBar(), 0)]
        drawn = args.frames or args.gui or args.traj
        shape = scene.protocol.batch_shape(scene) if scene is not None and drawn else None
        # InputError (exit 2) before any simulation; --system against the batch where its size is known.
        # The trajectory first: its check opens no window (the frames' --gui check may).
        traj_observers = trajectory_from_args(args, systems=shape[0] if shape else None)
        try:
            render_observers = traj_observers + observers_from_args(args, systems=shape[0] if shape else None)
        except BaseException:
            finish_observers(traj_observers)  # removes the trajectory folder its check made
            raise
        try:
            record = taigran.run_scene(
                scene,
                out=args.out,
                observers=observers + render_observers,
                force=args.force,
                resume=args.resume,
            )
        finally:
            finish_observers(render_observers)
    except taigran.InputError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"taigran: error: {exc}", file=sys.stderr)
        return 2
    except taigran.SimulationDiverged as exc:
        if args.debug:
            traceback.print_exc()
        print(f"taigran: the simulation diverged: {exc}", file=sys.stderr)
        print(
            "taigran: the systems that did not diverge were written, with null for the others",
            file=sys.stderr,
        )
        return 3
    except KeyboardInterrupt as exc:
        out_dir = getattr(exc, "out_dir", None)
        finished = getattr(exc, "record", None)
        if finished is not None:  # the stop came as the results were written: they are whole (the runner said so)
            print(finished.result.summary())
        elif out_dir is not None:
            print(f"\ntaigran: interrupted; finished systems and a checkpoint are in {out_dir}/ "
                  f"(continue with: python -m taigran.scene --resume {out_dir})", file=sys.stderr)  # fmt: skip
        else:
            print("\ntaigran: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - a bug of ours: say so plainly, traceback on request
        if args.debug:
            traceback.print_exc()
        print(f"taigran: internal error ({type(exc).__name__}: {exc}); rerun with --debug for the traceback "
              "and please report it", file=sys.stderr)  # fmt: skip
        return 1
    print(record.result.summary())
    before = getattr(record, "wall_s_before", 0.0) or 0.0
    resumed = f" ({before:.2f} s of it before the resume)" if before else ""
    print(f"wall time {record.wall_s:.2f} s{resumed} on {record.arch}; results in {record.out_dir}/")
    return 0


def _name_after_set(args) -> None:
    """``--set k=v NAME``: --set takes every word after it, NAME too; give NAME back.

    With NAME missing, the one word among the overrides without '=' is NAME when it is the last
    word or a scene that exists; any other word stays an override (and is reported as one).
    """
    if args.name or args.resume:
        return
    words = [k for k, o in enumerate(args.overrides) if "=" not in o]
    if len(words) != 1:
        return
    k = words[0]
    word = args.overrides[k]
    if k == len(args.overrides) - 1 or _is_scene(word):
        args.name = word
        del args.overrides[k]


def _is_scene(word: str) -> bool:
    try:
        taigran.config.resolve_scene_path(word)
    except taigran.InputError:
        return False
    return True


def _warn_threads(threads: int) -> None:
    cores = taigran.backend.available_cores()
    if threads > cores:
        warnings.warn(
            f"{threads} threads asked for on {cores} core{'s' if cores != 1 else ''}: the threads share the "
            f"cores and the run is slower, not faster (0, the default, uses all {cores})",
            ThreadsWarning,
            stacklevel=2,
        )


class ThreadsWarning(UserWarning):
    """More CPU threads asked for than the machine has cores."""


def _main_and_release() -> int:
    try:
        return main()
    finally:
        taigran.backend.shutdown()


if __name__ == "__main__":
    sys.exit(_main_and_release())

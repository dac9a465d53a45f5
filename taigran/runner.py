"""Run a scene end to end: backend, protocol, outputs. The CLI calls nothing else."""

from __future__ import annotations

import json
import os
import re
import sys
import tempfile
import time
import tomllib
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

try:
    import fcntl
except ImportError:  # Windows: no flock; runs there are not locked
    fcntl = None

from . import backend, estimate, interrupts, io
from .config import Scene, checkpoint_interval, load_scene, scene_from_dict, scene_toml
from .errors import InputError
from .io import probe_writable
from .observers import Attached
from .protocols import PROTOCOLS
from .run import run_clock


@dataclass
class RunRecord:
    """A finished run: the resolved scene, its result, where it was written and how long it took."""

    scene: Scene
    result: object
    out_dir: Path | None
    wall_s: float
    arch: str
    versions: dict
    wall_s_before: float = 0.0  # of ``wall_s``: the time the run had taken before it was resumed
    checkpoints_written: int = 0  # periodic checkpoints (output.checkpoint_every), the resumed parts' too

    def to_dict(self) -> dict:
        d = self.result.to_dict()
        d.update(scene=self.scene.to_dict(), versions=self.versions, arch=self.arch, wall_s=self.wall_s)
        d["checkpoints_written"] = self.checkpoints_written
        return d


def init_backend(scene: Scene) -> str:
    b = scene.backend
    backend.init(arch=b.arch, precision=b.precision, threads=b.threads or None)
    return backend.actual_arch()


RESULTS = "results.json"
CHECKPOINT = "checkpoint.npz"
SCENE_TOML = "scene.toml"  # the resolved scene: python -m taigran.scene DIR/scene.toml reruns it
MANIFEST = ".taigran-manifest.json"  # every file a run wrote; what --force removes
LOCK = ".taigran.lock"  # flock'ed while a run writes the folder; holds the pid
_OURS = (LOCK, MANIFEST)  # never listed in a manifest, never removed as stale


class OutputError(InputError):
    """The output folder could not be written at the end of a run; the results went to ``rescued``.

    An InputError (exit 2 from the CLI): the folder is what was wrong, not the run.
    """

    def __init__(self, field: str, out_dir: Path, reason: str, rescued: Path | None, record=None):
        where = f"the results were written to {rescued}/ instead" if rescued else "the results could not be saved"
        super().__init__(field, str(out_dir), f"a folder the results can be written to ({reason}); {where}")
        self.out_dir = out_dir
        self.rescued = rescued
        self.record = record


def make_new_dir(parent: Path, stem: str) -> Path:
    """parent/stem, or parent/stem-2, -3, ...: made with exist_ok=False, so two runs started together
    never share one."""
    k, path = 1, parent / stem
    while True:
        try:
            path.mkdir()
            return path
        except FileExistsError:
            k += 1
            path = parent / f"{stem}-{k}"


def os_error_reason(exc: OSError) -> str:
    """An OSError as one short phrase for a message: its strerror and file name."""
    if exc.strerror:
        return f"{exc.strerror}: {exc.filename}" if exc.filename else exc.strerror
    return str(exc) or type(exc).__name__


# ------------------------------------------------------------------ the output folder and its lock
class OutputFolder:
    """A folder a run writes: made, probed and locked before any work, released after the last write.

    The lock is ``fcntl.flock`` on ``.taigran.lock`` inside the folder; the OS drops it when the
    process ends however it ends, so a crashed run leaves no stale lock. Folders this run made
    that hold nothing when it is released (the run failed before writing) are removed again.

    From ``acquire`` to ``release`` Ctrl-C and SIGTERM are deferred (``interrupts.defer``): they
    only request a stop, which the protocol's driver turns into a checkpoint at its next chunk
    boundary, and which never cuts the final write (results, checkpoint, manifest) short.
    ``release`` says whether one was requested.
    """

    def __init__(self, path: Path, field: str, created: list[Path], fd: int, deferred: bool = False):
        self.path, self.field, self.created, self._fd = path, field, created, fd
        self._deferred = deferred

    @classmethod
    def acquire(cls, path: Path | None, field: str, scene: Scene | None = None, force: bool = False,
                existing: bool = False) -> OutputFolder:  # fmt: skip
        """``path`` None: a new folder under runs/ named after the scene. ``existing``: resume into it."""
        created: list[Path] = []
        deferred = interrupts.defer()  # a signal from here on cannot leave a half-made folder or a lock file
        try:
            if path is None:
                path, created = _claim_default(scene)
            elif not existing:
                created = make_dirs(path)
            fd = _lock(path, field)
        except OSError as exc:
            remove_empty_dirs(created)
            if deferred:
                interrupts.undefer()
            shown = str(path or "runs")
            raise InputError(field, shown, f"a folder taigran can create and write ({os_error_reason(exc)})") from None
        except BaseException:
            remove_empty_dirs(created)
            if deferred:
                interrupts.undefer()
            raise
        folder = cls(path, field, created, fd, deferred)
        try:
            probe_writable(path)
            held = None if force or existing else _earlier_run(path)
            if held is not None:
                raise InputError(field, str(path), f"a new or empty folder: {held}")
        except OSError as exc:
            folder.release()
            why = os_error_reason(exc)
            raise InputError(field, str(path), f"a folder taigran can create and write ({why})") from None
        except BaseException:
            folder.release()
            raise
        return folder

    def release(self) -> bool:
        """Drop the lock (removing the lock file) and any folder this run made that stayed empty;
        end the deferral of signals. Whether a stop was requested while the folder was held."""
        if self._fd is None:
            return False
        try:
            (self.path / LOCK).unlink(missing_ok=True)  # while held: a waiting run re-checks the inode
            pending = False
        except OSError:
            pending = True  # Windows: an open file cannot be removed; try again once it is closed
        os.close(self._fd)
        self._fd = None
        if pending:
            try:
                (self.path / LOCK).unlink(missing_ok=True)
            except OSError:
                pass
        remove_empty_dirs(self.created)
        if self._deferred:
            self._deferred = False
            return interrupts.undefer()
        return False


def _earlier_run(path: Path) -> str | None:
    """What an earlier run left in ``path`` that a new run would overwrite, in words; None if nothing."""
    if (path / CHECKPOINT).exists():
        return (
            f"it holds an interrupted run's {CHECKPOINT} (continue that run with --resume {path}; --force discards it)"
        )
    if (path / RESULTS).exists():
        try:
            complete = json.loads((path / RESULTS).read_text()).get("complete", True) is not False
        except (OSError, ValueError, AttributeError):
            complete = True  # unreadable: still a results.json this run would replace
        if not complete:
            return (
                f"it holds the partial {RESULTS} of an interrupted run, with no checkpoint to resume from "
                "(use --force to overwrite)"
            )
        return f"it already holds {RESULTS} (use --force to overwrite)"
    if (path / MANIFEST).exists():
        left = sorted(rel for rel in (read_manifest(path) or {}) if (path / rel).is_file())
        if left:
            shown = ", ".join(left[:5]) + (f" and {len(left) - 5} more" if len(left) > 5 else "")
            return f"it holds files an earlier run wrote ({shown}, listed in {MANIFEST}; use --force to overwrite)"
        return f"it holds {MANIFEST} of an earlier run whose files are gone (use --force to reuse it)"
    return None


def make_dirs(path: Path) -> list[Path]:
    """mkdir -p; the folders it made, outermost first."""
    missing, p = [], path
    while not os.path.lexists(p) and p != p.parent:
        missing.append(p)
        p = p.parent
    path.mkdir(parents=True, exist_ok=True)
    if not path.is_dir():
        raise NotADirectoryError(20, "Not a directory", str(path))
    return missing[::-1]


def _claim_default(scene: Scene) -> tuple[Path, list[Path]]:
    """runs/NAME-DATE-TIME[-k]: made with exist_ok=False, so two runs started together get two folders."""
    created = make_dirs(Path("runs"))
    try:
        path = make_new_dir(Path("runs"), f"{scene.scene.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    except BaseException:
        remove_empty_dirs(created)
        raise
    return path, created + [path]


def remove_empty_dirs(created: list[Path]) -> None:
    """Remove the folders make_dirs made, innermost first, where they are still empty."""
    for d in reversed(created):
        try:
            d.rmdir()  # only if empty: never anything a person put there
        except OSError:
            return


class LockHeld(Exception):
    """Another process holds the lock file; ``holder`` is the pid it wrote there."""

    def __init__(self, holder: str):
        super().__init__(holder)
        self.holder = holder


def open_lock(path: Path, wait: bool = False) -> int:
    """Open ``path``, take its exclusive flock and write this pid in it; the open fd (closing it lets
    go). With ``wait`` a held lock is waited for, else LockHeld names its holder. A lock taken on a
    file its holder removed while letting go (as a run does) is taken again on the new file."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        try:
            if fcntl is not None:
                fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            os.lseek(fd, 0, os.SEEK_SET)  # not os.pread: Windows has none
            holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise LockHeld(holder) from None
        except BaseException:
            os.close(fd)
            raise
        try:  # the run that held it may have removed the lock file just before releasing it
            st, now = os.fstat(fd), os.stat(path)
            same = (st.st_dev, st.st_ino) == (now.st_dev, now.st_ino)
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, f"{os.getpid()}\n".encode())
    except BaseException:
        os.close(fd)
        raise
    return fd


def _lock(folder: Path, field: str) -> int:
    try:
        return open_lock(folder / LOCK)
    except LockHeld as held:
        raise InputError(
            field, str(folder), f"a folder no other run is writing: another taigran run (pid {held.holder}) holds it"
        ) from None


# ------------------------------------------------------------------ running a scene
def run_scene(
    scene: Scene | str | None,
    overrides: dict | list[str] | None = None,
    out: str | Path | None = None,
    observers: list[Attached] | None = None,
    write: bool = True,
    force: bool = False,
    resume: str | Path | None = None,
) -> RunRecord:
    """Load (if given a name), run and, unless ``write=False``, write a scene's outputs.

    The output folder is made, probed and locked before any work (an InputError if it cannot be
    written or another run holds it) and stays locked until the last file is written. A run in
    which some systems diverged writes the others' results, then raises the first divergence.
    An existing results folder is only overwritten with ``force``, which first removes the files
    the previous run's manifest lists. If the folder cannot be written at the end after all, the
    results go to a fallback folder (``rescue_dirs``) and an OutputError says where.

    Ctrl-C and SIGTERM are deferred while the folder is held (see ``OutputFolder``): during the
    protocol they stop it at the next chunk boundary, and ``Interrupted`` is raised once its
    checkpoint and partial results are written. A stop requested while a finished run's results
    are being written lets the write finish, then is honoured: a note on stderr says the results
    are complete and where, and ``StoppedAfterWriting`` (a KeyboardInterrupt: the CLI exits 130, a
    loop over runs stops) carries the finished record. ``wall_s`` of a resumed run is the whole
    run's, the interrupted part's (``wall_s_before``) included.
    """
    folder = None
    checkpoint = None
    if resume is not None:
        if overrides or scene is not None:
            raise InputError("--resume", str(resume), "alone: the scene and its overrides come from the folder")
        path = Path(resume)
        if not (path / RESULTS).is_file() and not (path / CHECKPOINT).is_file():
            raise InputError("--resume", str(path), f"a folder written by an interrupted run (no {RESULTS} here)")
        folder = OutputFolder.acquire(path, "--resume", existing=True)
        try:
            scene, checkpoint = load_checkpoint(path)
        except BaseException:
            folder.release()
            raise
    else:
        if not isinstance(scene, Scene):
            scene = load_scene(scene, overrides)
        estimate.check_memory(scene)  # before the folder: a batch the memory cannot hold dies late otherwise
        if write:
            path = Path(out) if out else Path(scene.output.dir) if scene.output.dir else None
            folder = OutputFolder.acquire(path, "--out", scene, force=force)
    try:
        record = _run(scene, checkpoint, folder, observers)
    except BaseException:
        if folder is not None:
            folder.release()
        raise
    if folder is not None and folder.release():
        print(
            f"taigran: a stop was requested as the run finished; its results were written whole to {record.out_dir}/ "
            "(nothing to resume)",
            file=sys.stderr,
        )
        raise StoppedAfterWriting(record)
    return record


def _run(scene: Scene, checkpoint: dict | None, folder: OutputFolder | None, observers) -> RunRecord:
    start = time.perf_counter()
    before = 0.0  # the wall time of the run this one resumes
    periodic = Periodic(folder, scene)
    if checkpoint is not None:
        checkpoint = dict(checkpoint)
        before = float(checkpoint.pop("wall_s_before", 0.0) or 0.0)
        periodic.written = int(checkpoint.pop("checkpoints_written", 0) or 0)
    # One line before a long run starts, with what would shorten it; checkpoints only where a folder is written.
    estimate.warn_if_long(scene, checkpoints=folder is not None)
    arch = init_backend(scene)
    try:
        # One run clock through the in-process resumes: the progress goes on from where it was.
        with interrupts.deferred(), interrupts.schedule(periodic.plan), run_clock(before):
            try:
                while True:
                    try:
                        result = PROTOCOLS[scene.protocol.kind].run(scene, observers, resume=checkpoint)
                        break
                    except interrupts.CheckpointDue as exc:  # saved, then resumed from as --resume would
                        checkpoint = periodic.save(exc.state, before + time.perf_counter() - start)
            finally:
                _run_ended(observers)
    except interrupts.RunInterrupted as exc:
        # A checkpoint is written whenever the protocol gave one (engine state or protocol meta);
        # results.json too, partial where the protocol had finished systems, so --resume finds the scene.
        state = exc.state
        if folder is None or not (state.get("sim") is not None or state.get("meta") or "result" in state):
            raise Interrupted(None) from None
        partial, elapsed = None, time.perf_counter() - start
        if "result" in state:
            partial = RunRecord(scene, state["result"], None, before + elapsed, arch, backend.versions(), before,
                                periodic.written)  # fmt: skip

        def write_partial(out_dir: Path) -> None:
            # The checkpoint first: it holds the scene too, so a folder a killed write left with only
            # the checkpoint still resumes.
            save_checkpoint(out_dir, periodic.payload(state, before + elapsed), scene)
            if partial is not None:
                write_outputs(partial, out_dir)
            else:
                io.write_json(out_dir / RESULTS, {"complete": False, "scene": scene.to_dict()})
                write_scene_toml(out_dir, scene)

        where, _ = _write_or_rescue(folder, scene, write_partial, drop_checkpoint=False)
        raise Interrupted(where) from None
    wall = before + time.perf_counter() - start
    record = RunRecord(scene, result, None, wall, arch, backend.versions(), before, periodic.written)
    if folder is not None:
        where, reason = _write_or_rescue(folder, scene, lambda d: write_outputs(record, d), drop_checkpoint=True)
        record.out_dir = where
        if reason is not None:
            raise OutputError(folder.field, folder.path, reason, where, record)
    error = getattr(result, "error", None)
    if error is not None:
        raise error  # after the finished systems are written
    return record


def _run_ended(observers: list[Attached] | None) -> None:
    """Tell the observers that have a ``run_ended()`` method (the progress bar) that the run's stepping
    is over, before its outputs are written: the bar writes its last report if it held it back."""
    for a in observers or []:
        hook = getattr(a.observer, "run_ended", None)
        if callable(hook):
            hook()


class Periodic:
    """The periodic checkpoints of one run into ``folder`` (``output.checkpoint_every``).

    ``plan`` is the schedule the driver follows (None: no folder, or "off"). ``save`` writes a
    checkpoint the driver's CheckpointDue carried and returns what the run resumes from: exactly
    what ``load_checkpoint`` would read back, so the in-process resume is a ``--resume``. The
    first one of a run also writes scene.toml and the manifest (after removing what an earlier
    run listed there, as the final write would); the checkpoint is listed without a hash, for it
    is replaced at every checkpoint after that with no manifest write (the zip's own CRCs and the
    atomic replace keep it whole). A checkpoint that cannot be written is warned of; the run goes on.
    """

    def __init__(self, folder: OutputFolder | None, scene: Scene):
        self.folder, self.scene = folder, scene
        steps, seconds = checkpoint_interval(scene.output.checkpoint_every, scene.source)
        wanted = folder is not None and (steps is not None or seconds is not None)
        self.plan = interrupts.Schedule(steps, seconds) if wanted else None
        self.written = 0  # periodic checkpoints written, those of the runs this one resumes included
        self._listed = False  # this run's manifest lists its checkpoint and scene.toml

    def payload(self, state: dict, wall_s: float) -> dict:
        return {**state, "wall_s_before": wall_s, "checkpoints_written": self.written}

    def save(self, state: dict, wall_s: float) -> dict:
        self.written += 1
        payload = self.payload(state, wall_s)
        try:
            if self._listed:
                save_checkpoint(self.folder.path, payload, self.scene)
            else:
                _write_with_manifest(self.folder.path, self.scene, lambda d: self._first(d, payload),
                                     drop_checkpoint=False, unhashed=(CHECKPOINT,))  # fmt: skip
                self._listed = True
        except OSError as exc:
            self.written -= 1
            print(f"taigran: could not write a periodic checkpoint to {self.folder.path}/ ({os_error_reason(exc)}); "
                  "the run goes on", file=sys.stderr)  # fmt: skip
        self.plan.restart()
        return {**as_read_back(payload), "wall_s_before": wall_s, "checkpoints_written": self.written}

    def _first(self, out_dir: Path, payload: dict) -> None:
        write_scene_toml(out_dir, self.scene)  # first: a folder with a checkpoint always has its scene.toml
        save_checkpoint(out_dir, payload, self.scene)


class Interrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C or SIGTERM; ``out_dir`` holds its partial results and checkpoint."""

    def __init__(self, out_dir: Path | None):
        super().__init__("interrupted")
        self.out_dir = out_dir


class StoppedAfterWriting(KeyboardInterrupt):
    """Ctrl-C or SIGTERM came while a finished run's results were being written; the write was
    finished first. ``record`` is the whole run; its ``out_dir`` holds complete results."""

    def __init__(self, record: RunRecord):
        super().__init__("interrupted")
        self.record = record


def write_outputs(record: RunRecord, out_dir: Path) -> None:
    """results.json (every number, the scene, versions, timing), then the protocol's own files."""
    out_dir.mkdir(parents=True, exist_ok=True)
    record.out_dir = out_dir
    io.write_json(out_dir / RESULTS, record.to_dict())
    write_scene_toml(out_dir, record.scene)
    record.result.write(out_dir, record.scene)


def write_scene_toml(out_dir: Path, scene: Scene) -> None:
    """scene.toml: the resolved scene, every section, defaults and --set overrides included, with
    output.dir left empty so that rerunning it makes a new folder instead of colliding with this one."""
    data = scene.to_dict()
    data["output"] = {**data["output"], "dir": ""}
    header = (
        f"The scene of the run in this folder, every default and --set override resolved ({scene.scene.name}).\n"
        "Rerun it, to the same bits: python -m taigran.scene DIR/scene.toml [--out NEW_DIR]\n"
        "(output.dir is left empty here: the rerun writes a new folder under runs/, or --out)"
    )
    io.atomic_write_text(out_dir / SCENE_TOML, scene_toml(data, header))


# ------------------------------------------------------------------ writing, the manifest, the fallback
def rescue_dirs() -> list[Path]:
    """Where results go when their folder cannot be written, in order of preference.

    ``$TAIGRAN_RESCUE_DIR``, else ``$XDG_CACHE_HOME/taigran/rescued`` (``~/.cache/...``): a per-user
    folder that survives a reboot, beside taigran's kernel cache; then the system temp folder,
    for a home that cannot be written either.
    """
    env = os.environ.get("TAIGRAN_RESCUE_DIR")
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    first = Path(env) if env else Path(cache) / "taigran" / "rescued"
    return [first, Path(tempfile.gettempdir()) / "taigran-rescued"]


def _write_or_rescue(folder: OutputFolder, scene: Scene, writer, drop_checkpoint: bool) -> tuple[Path, str | None]:
    """Write into the locked folder; on an OSError, into a new fallback folder: (where, why not there).

    One fallback write at most: the first of ``rescue_dirs`` in which a new folder can be made gets
    it (one that cannot be made is no attempt; the next is tried). A write that fails there too
    is not tried again elsewhere (a limit such as ``ulimit -f`` fails the same way everywhere, and
    every copy would be one more partial one); a fallback folder it left empty is removed.
    """
    try:
        _write_with_manifest(folder.path, scene, writer, drop_checkpoint)
        return folder.path, None
    except OSError as exc:
        reason = os_error_reason(exc)
    print(
        f"taigran: could not write {folder.path}/ ({reason}); writing the results to a fallback folder", file=sys.stderr
    )
    name = re.sub(r"[^\w.-]+", "_", scene.scene.name) or "run"
    stamp = time.strftime("%Y%m%d-%H%M%S")
    failures = []
    for base in rescue_dirs():
        made: list[Path] = []
        try:
            made = make_dirs(base)
            rescue = make_new_dir(base, f"{name}-{stamp}")
        except OSError as exc:
            remove_empty_dirs(made)
            failures.append(f"{base}: {os_error_reason(exc)}")
            continue
        try:
            _write_with_manifest(rescue, scene, writer, drop_checkpoint=False)
        except OSError as exc:
            remove_empty_dirs([*made, rescue])  # only where nothing got written
            kept = f" (what it wrote is left in {rescue}/)" if rescue.exists() else ""
            failures.append(f"{base}: {os_error_reason(exc)}{kept}")
            break
        print(f"taigran: the results of this run are in {rescue}/", file=sys.stderr)
        return rescue, reason
    raise OutputError(folder.field, folder.path, f"{reason}; fallback folders failed too: {'; '.join(failures)}", None)


def _listing(folder: Path) -> dict[str, tuple]:
    """The files in ``folder`` (not its subfolders: a run writes none, and --out may be a big tree)
    with what changes when one is rewritten."""
    out = {}
    with os.scandir(folder) as entries:
        for e in entries:
            if e.name in _OURS or (e.name.startswith(".") and e.name.endswith(".tmp")):
                continue
            try:
                if not e.is_file(follow_symlinks=False):
                    continue
                st = e.stat(follow_symlinks=False)
            except FileNotFoundError:
                continue
            out[e.name] = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    return out


def _write_with_manifest(out_dir: Path, scene: Scene, writer, drop_checkpoint: bool, unhashed=()) -> list[str]:
    """Remove the previous run's files, run ``writer(out_dir)`` and list what it wrote in the manifest
    (``unhashed``: files listed with no size or hash, for they are rewritten without a manifest write)."""
    previous, unknown = _previous_files(out_dir)
    for rel in previous:
        if rel != CHECKPOINT:  # kept until this run's results are safely written
            (out_dir / rel).unlink(missing_ok=True)
    before = _listing(out_dir)
    done = False
    try:
        writer(out_dir)
        if drop_checkpoint:
            (out_dir / CHECKPOINT).unlink(missing_ok=True)
        done = True
    finally:
        try:  # even after a failure: a later --force can then remove what got written
            after = _listing(out_dir)
            written = [rel for rel, st in after.items() if before.get(rel) != st]
            written += [rel for rel in previous if rel in after and rel not in written]  # the kept checkpoint
            if written:
                _write_manifest(out_dir, scene, sorted(written), unhashed)
            else:  # nothing of this run's or an earlier one's is left to list
                (out_dir / MANIFEST).unlink(missing_ok=True)
        except OSError:
            if done:
                raise
    left = [rel for rel in unknown if rel not in written]
    if left:
        warnings.warn(
            f"{out_dir} had no {MANIFEST}: {RESULTS} was replaced; "
            f"{', '.join(left[:10])}{' ...' if len(left) > 10 else ''} (files not listed in any manifest) "
            "left in place (delete them if stale)",
            stacklevel=3,
        )
    return written


def _write_manifest(out_dir: Path, scene: Scene, files: list[str], unhashed=()) -> None:
    entries = []
    for rel in files:
        p = out_dir / rel
        if rel in unhashed:  # a periodic checkpoint: replaced without rewriting the manifest
            entries.append({"path": rel, "rewritten": "periodically"})
            continue
        entries.append({"path": rel, "bytes": p.stat().st_size, "sha256": io.sha256_file(p)})
    io.write_json(
        out_dir / MANIFEST,
        {
            "format": "taigran-manifest",
            "version": 1,
            "scene": scene.scene.name,
            "scene_sha256": scene_hash(scene),
            "pid": os.getpid(),
            "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "files": entries,
        },
    )


def read_manifest(folder: Path) -> dict | None:
    """A folder's manifest: {relative path: entry}; None if it has none or it cannot be read."""
    try:
        data = json.loads((folder / MANIFEST).read_text())
        entries = {e["path"]: e for e in data["files"]}
    except FileNotFoundError:
        return None
    except (OSError, ValueError, TypeError, KeyError) as exc:
        warnings.warn(f"{folder / MANIFEST} cannot be read ({exc}); ignoring it", stacklevel=2)
        return None
    return {rel: e for rel, e in entries.items() if _inside(rel)}


def _inside(rel) -> bool:
    """A plain name of a file directly in the folder (a run writes no subfolders): a manifest never
    makes --force touch anything elsewhere. Symlinks are refused where the files are looked at."""
    if not isinstance(rel, str) or not rel or rel in (".", "..") or rel in _OURS:
        return False
    # "/" and "\\" on every system (a manifest may come from another); ":" is a drive on Windows
    return not any(c in rel for c in ("/", "\\", ":", "\0")) and not os.path.isabs(rel)


def _previous_files(folder: Path) -> tuple[list[str], list[str]]:
    """The files an earlier run wrote here (its manifest's list, those still plain files), and the
    files that may be an earlier run's but are not known to be.

    A folder with results.json or checkpoint.npz but no manifest (a taigran older than manifests
    wrote it, or a run was killed before writing its manifest): only the files the runner itself
    always writes (those two and scene.toml) are known to be a run's; the others are left in
    place, and named in a warning unless this run rewrites them.
    """
    listed, unknown = read_manifest(folder), []
    if listed is None:
        if not (folder / RESULTS).exists() and not (folder / CHECKPOINT).exists():
            return [], []
        listed = {RESULTS: {}, CHECKPOINT: {}, SCENE_TOML: {}}
        unknown = sorted(set(_listing(folder)) - set(listed))
    return [rel for rel in listed if (folder / rel).is_file() and not (folder / rel).is_symlink()], unknown


# ------------------------------------------------------------------ checkpoints
def scene_hash(scene: Scene) -> str:
    """sha256 of the canonical JSON of ``scene.to_dict()``."""
    return io.sha256_text(io.canonical_json(scene.to_dict()))


def save_checkpoint(out_dir: Path, state: dict, scene: Scene | None = None) -> None:
    """checkpoint.npz: the engine state (``sim_*`` arrays), the protocol's meta, the scene and its hash,
    (``state["wall_s_before"]``) the wall time the run had taken and (``"checkpoints_written"``) the
    periodic checkpoints it wrote. Atomic (``io.atomic_open``: a temporary file beside it, fsync,
    os.replace): a run killed while writing it leaves the previous checkpoint whole."""
    arrays = {f"sim_{k}": v for k, v in (state.get("sim") or {}).items()}
    extra = {}
    if state.get("wall_s_before") is not None:
        extra["wall_s_before"] = np.array(float(state["wall_s_before"]))
    if state.get("checkpoints_written"):
        extra["checkpoints_written"] = np.array(int(state["checkpoints_written"]))
    if scene is not None:
        text = io.canonical_json(scene.to_dict())
        extra.update(scene=np.array(text), scene_sha256=np.array(io.sha256_text(text)))
    meta = _meta_text(state.get("meta"))
    with io.atomic_open(out_dir / CHECKPOINT, "wb") as fh:
        np.savez(fh, meta=np.array(meta), **extra, **arrays)


def as_read_back(state: dict) -> dict:
    """The engine state and meta of ``state`` as ``load_checkpoint`` reads them back from the file
    ``save_checkpoint`` writes: the arrays as NumPy arrays, the meta through its JSON."""
    sim = {k: np.array(np.asanyarray(v)) for k, v in (state.get("sim") or {}).items()}
    return {"sim": sim or None, "meta": json.loads(_meta_text(state.get("meta")))}


def _meta_text(meta: dict | None) -> str:
    """A protocol's meta as the checkpoint's JSON: arrays as lists (io._clean alone would make a
    one-element array a number and refuse a longer one), non-finite numbers as null."""

    def plain(obj):
        if isinstance(obj, np.ndarray):
            return obj.tolist()
        if isinstance(obj, dict):
            return {k: plain(v) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return [plain(v) for v in obj]
        return obj

    return json.dumps(io._clean(plain(meta or {})))


def scene_differences(a: dict, b: dict) -> list[str]:
    """The dotted keys whose values differ between two scene dicts."""
    fa, fb = io.flatten(a), io.flatten(b)
    missing = object()
    return sorted(k for k in set(fa) | set(fb) if fa.get(k, missing) != fb.get(k, missing))


def load_checkpoint(folder: Path) -> tuple[Scene, dict]:
    """The scene a folder's results were made with, and the checkpoint to continue from.

    Refused (InputError, naming the file): a results.json or checkpoint.npz that cannot be read
    whole, a checkpoint that differs from what the manifest says was written, and a scene in
    results.json that differs from the checkpoint's (the dotted keys are listed). A folder with
    the checkpoint but no results.json (a run killed while writing them: the checkpoint is
    written first) resumes with the checkpoint's scene.
    """
    folder = Path(folder)
    results, ckpt = folder / RESULTS, folder / CHECKPOINT
    if not results.is_file() and not ckpt.is_file():
        raise InputError("--resume", str(folder), f"a folder written by an interrupted run (no {RESULTS} here)")
    if not ckpt.is_file():
        raise InputError("--resume", str(folder), _no_checkpoint(folder))
    data = None
    if results.is_file():
        try:
            data = json.loads(results.read_text())
            if not isinstance(data, dict) or not isinstance(data.get("scene"), dict):
                raise ValueError("no scene in it")
        except (OSError, ValueError) as exc:
            raise InputError(
                "--resume", str(results), f"the results of an interrupted run, readable whole ({exc}): it is damaged"
            ) from None
    listed = (read_manifest(folder) or {}).get(CHECKPOINT, {})
    if listed.get("sha256") and io.sha256_file(ckpt) != listed["sha256"]:
        raise InputError(
            "--resume", str(ckpt), f"the checkpoint the run wrote: its sha256 differs from {MANIFEST}'s (damaged?)"
        )
    try:
        with np.load(ckpt, allow_pickle=False) as z:
            sim = {k[4:]: np.array(z[k]) for k in z.files if k.startswith("sim_")}
            meta = json.loads(str(z["meta"]))
            stored = str(z["scene"]) if "scene" in z.files else None
            stored_hash = str(z["scene_sha256"]) if "scene_sha256" in z.files else None
            before = float(z["wall_s_before"]) if "wall_s_before" in z.files else 0.0
            written = int(z["checkpoints_written"]) if "checkpoints_written" in z.files else 0
    except Exception as exc:  # noqa: BLE001 - zip, npy and JSON each fail in their own way on a damaged file
        raise InputError(
            "--resume",
            str(ckpt),
            f"a checkpoint readable whole ({type(exc).__name__}: {exc}): it is truncated or damaged",
        ) from None
    checkpoint = {"sim": sim or None, "meta": meta, "wall_s_before": before, "checkpoints_written": written}
    if stored is None:  # a checkpoint from before scenes were stored in them
        if data is None:
            raise InputError(
                "--resume", str(folder), f"a folder written by an interrupted run (no {RESULTS} here, and "
                f"{CHECKPOINT} does not record its scene)"
            )  # fmt: skip
        warnings.warn(f"{ckpt} does not record its scene; resuming with the scene in {results}", stacklevel=2)
        return scene_from_dict(data["scene"], str(results)), checkpoint
    if io.sha256_text(stored) != stored_hash:
        raise InputError("--resume", str(ckpt), "a checkpoint whose scene matches its hash: it is damaged")
    ck_scene = scene_from_dict(json.loads(stored), str(ckpt))
    _check_scene_toml(folder, ck_scene)
    if data is None:
        return ck_scene, checkpoint
    scene = scene_from_dict(data["scene"], str(results))
    diff = scene_differences(_canonical(scene), _canonical(ck_scene))
    if diff:
        raise InputError(
            "--resume",
            str(folder),
            f"a folder whose {RESULTS} has the scene its {CHECKPOINT} was made with; they differ at {_keys(diff)}",
        )
    return ck_scene, checkpoint


def _canonical(scene: Scene) -> dict:
    return json.loads(io.canonical_json(scene.to_dict()))


def _keys(diff: list[str]) -> str:
    return ", ".join(diff[:12]) + (f" and {len(diff) - 12} more" if len(diff) > 12 else "")


def _no_checkpoint(folder: Path) -> str:
    """Why a folder without checkpoint.npz cannot be resumed, as results.json tells it."""
    rerun = f"python -m taigran.scene {folder / SCENE_TOML} --out NEW_DIR" if (folder / SCENE_TOML).is_file() else None
    try:
        data = json.loads((folder / RESULTS).read_text())
        complete = data.get("complete", True) is not False
    except (OSError, ValueError, AttributeError) as exc:
        why = f"its {RESULTS} cannot be read ({exc}) and it has no {CHECKPOINT} to resume from"
        return f"a folder written by an interrupted run: {why}" + (f"; rerun the scene without --resume: {rerun}"
                                                                    if rerun else "")  # fmt: skip
    if complete:
        return "an interrupted run's folder: this one has no checkpoint (it finished)"
    # results.json says the run was stopped, but the state to go on from is gone: say so, not "it finished"
    how = f"{rerun} (or --out {folder} --force to replace this folder)" if rerun else "with a new --out or --force"
    return (
        f"a folder an interrupted run can be resumed from: its {RESULTS} says the run did not finish "
        f"(complete: false), but its {CHECKPOINT} is missing, so it cannot be resumed; rerun the scene "
        f"without --resume: {how}"
    )


def _check_scene_toml(folder: Path, ck_scene: Scene) -> None:
    """Refuse a resume whose scene.toml was edited after the run wrote it: a resume continues the scene
    the checkpoint was made with, so the edit would be silently reverted (scene.toml rewritten)."""
    path = folder / SCENE_TOML
    if not path.is_file():
        return  # a run killed before writing it, or removed by hand: the resume writes it again
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(
            "--resume", str(path), f"the scene the interrupted run wrote, readable ({exc}): it was edited or damaged"
        ) from None
    edited = _canonical(scene_from_dict(data, str(path)))
    wrote = _canonical(ck_scene)
    for d in (edited, wrote):  # written empty on purpose (a rerun of the file makes a new folder)
        d.get("output", {}).pop("dir", None)
    diff = scene_differences(edited, wrote)
    if diff:
        raise InputError(
            "--resume",
            str(path),
            f"the scene its run was started with ({CHECKPOINT}'s); it was edited at {_keys(diff)}: a resume continues "
            "the run as it was started (to run the edited scene, run the file without --resume, with a new --out)",
        )

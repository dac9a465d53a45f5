"""Tasks: points grouped so that one Taichi start-up and compile serve many of them, and the run of one.

Points that differ only in their configuration (a placement enumeration) go into one task whose
scene holds all their configurations in one engine batch (``merged``); the batch's result is then
split per configuration into each point's folder. Other points of one kind and lattice run one
after another in the same worker process, which reuses Taichi and its compiled kernels.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from .. import backend, io
from ..config import Scene, protocol_sections, scene_from_dict
from ..errors import InputError, SimulationDiverged
from ..runner import LOCK, RESULTS, RunRecord, open_lock, run_scene, write_scene_toml
from .points import Point, physics_dict
from .points import point_id as id_of

MAX_BATCH = 256  # points per task at most: a task's batch stays a few seconds to minutes


@dataclass(frozen=True)
class Task:
    """Points run together in one worker call; ``merged``: as one engine batch."""

    key: str
    points: tuple[Point, ...]
    merged: bool


# ------------------------------------------------------------------ grouping
def config_of(scene: dict) -> str | None:
    """The one configuration a mergeable point's scene names (its protocol's ``batch_config``), else None."""
    return protocol_sections()[scene["protocol"]["kind"]].batch_config(scene)


def shape_key(scene: dict) -> str:
    """Equal for points that can share one batch: their physics with the configuration left out
    (mergeable points), or their kind and lattice (points run one after another)."""
    if config_of(scene) is not None:
        d = physics_dict(scene)
        protocol_sections()[d["protocol"]["kind"]].with_configs(d, [])  # the configuration left out
        return "merge:" + io.canonical_json(d)
    asm = scene["assembly"]
    return f"serial:{scene['protocol']['kind']}:{asm['columns']}x{asm['rows']}"


def batch_size(n_points: int, workers: int) -> int:
    """About four tasks per worker (load balance, a lost worker costs little), at most MAX_BATCH."""
    return max(1, min(MAX_BATCH, math.ceil(n_points / (4 * max(workers, 1)))))


def make_tasks(points: list[Point], batch: int) -> list[Task]:
    """Points grouped by shape_key (in first-seen order), each group cut into tasks of ``batch``."""
    groups: dict[str, list[Point]] = {}
    for p in points:
        groups.setdefault(shape_key(p.scene), []).append(p)
    tasks = []
    for key, group in groups.items():
        for start in range(0, len(group), batch):
            chunk = tuple(group[start : start + batch])
            merged = key.startswith("merge:") and len(chunk) > 1
            # named by all its points: a scheduler shared by several sweeps never mixes two tasks up
            name = io.sha256_text(" ".join(p.id for p in chunk))[:16]
            tasks.append(Task(f"taigran-{name}-{len(chunk)}", chunk, merged))
    return tasks


# ------------------------------------------------------------------ reading a point's folder
def read_complete(folder: Path, point_id: str | None = None) -> dict | None:
    """The folder's results.json if it is whole and complete (and, given ``point_id``, of that point)."""
    try:
        data = json.loads((folder / RESULTS).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("complete", True) is False or not isinstance(data.get("scene"), dict):
        return None
    if point_id is not None and id_of(data["scene"]) != point_id:
        return None
    return data


def status_of(results: dict) -> str:
    """ "diverged" when a system of the point diverged (its numbers are null), else "done"."""
    systems = results.get("status")
    if isinstance(systems, list) and "diverged" in systems:
        return "diverged"
    return "diverged" if any("DIVERGED" in str(n) for n in results.get("notes") or []) else "done"


@contextlib.contextmanager
def point_lock(folder: Path):
    """Hold the point folder's lock (waiting for another writer to finish first).

    The runner's lock file: a run (run_scene) and a sweep's writer exclude each other. The runner
    removes the file as it lets go, so a lock taken on a file that is no longer the folder's is
    taken again on the new one (as the runner does).
    """
    folder.mkdir(parents=True, exist_ok=True)
    fd = open_lock(folder / LOCK, wait=True)  # blocking: the other writer is finishing this very point
    try:
        yield
    finally:
        os.close(fd)


# ------------------------------------------------------------------ running a task
def run_task(task: Task, root: str, threads: int | None = None) -> list[dict]:
    """Run the task's points that are not complete yet; (point id, results.json dict, status) per point.

    Idempotent: a point whose folder already holds complete results (an earlier try of this task,
    killed part way) is read, not run again. ``threads`` overrides backend.threads (a Dask worker
    runs one point at a time on one core).
    """
    use_worker_cache()
    root_dir = Path(root)
    out, todo = [], []
    for p in task.points:
        done = read_complete(root_dir / p.id, p.id)
        if done is not None:
            out.append({"id": p.id, "status": status_of(done), "results": done})
        else:
            todo.append(p)
    if task.merged and len(todo) > 1:
        try:
            return out + run_merged(todo, root_dir, threads, task.key)
        except SimulationDiverged:
            pass  # some system diverged: run the points one by one, so only its own point fails
    return out + [run_alone(p, root_dir, threads) for p in todo]


def scene_of(point: Point, threads: int | None) -> Scene:
    d = point.scene if threads is None else {**point.scene, "backend": {**point.scene["backend"], "threads": threads}}
    return scene_from_dict(d, f"sweep point {point.id}")


def run_alone(point: Point, root: Path, threads: int | None) -> dict:
    """One point through run_scene into its own folder; a lock held by another writer is waited for."""
    folder = root / point.id
    with point_lock(folder):
        done = read_complete(folder, point.id)  # the other writer may have finished it
    if done is not None:
        return {"id": point.id, "status": status_of(done), "results": done}
    scene = scene_of(point, threads)
    try:
        run_scene(scene, out=folder, observers=[], force=True)
    except SimulationDiverged as exc:
        results = read_complete(folder, point.id) or write_diverged(folder, point, scene, exc)
        return {"id": point.id, "status": "diverged", "results": results}
    except InputError as exc:
        if "another taigran run" not in str(exc):
            raise
        with point_lock(folder):  # another try of this task writes it: wait, then read what it wrote
            pass
        results = read_complete(folder, point.id)
        if results is None:
            raise
        return {"id": point.id, "status": status_of(results), "results": results}
    return {"id": point.id, "status": "done", "results": json.loads((folder / RESULTS).read_text())}


def write_diverged(folder: Path, point: Point, scene: Scene, exc: SimulationDiverged) -> dict:
    """results.json of a point whose run diverged before it had any result to write (collide, pull).

    A diverged point is a finished point: its outcome is deterministic, so it is written complete
    (status "diverged", the divergence in its notes) and a rerun of the sweep does not run it again.
    """
    with point_lock(folder):
        done = read_complete(folder, point.id)
        if done is not None:  # another try of this task wrote it meanwhile: keep that one
            return done
        data = {"complete": True, "status": ["diverged"], "diverged": str(exc), "notes": [f"DIVERGED: {exc}"],
                "scene": scene.to_dict(), "versions": backend.versions(),
                "sweep": {"id": point.id, "params": point.params}}  # fmt: skip
        write_scene_toml(folder, scene)
        io.write_json(folder / RESULTS, data)  # last: what marks the point complete
        return json.loads(json.dumps(io._clean(data)))


def run_merged(points: list[Point], root: Path, threads: int | None, key: str) -> list[dict]:
    """The points' configurations as one batch (run_scene, nothing written), split into their folders."""
    scenes = [scene_of(p, threads) for p in points]
    configs = [config_of(p.scene) for p in points]
    merged = merged_scene(points[0], configs, threads)
    start = time.perf_counter()
    record = run_scene(merged, observers=[], write=False)
    share = (time.perf_counter() - start) / len(points)
    out = []
    for p, sc, config in zip(points, scenes, configs, strict=True):
        sub = split_result(record.result, config, set(configs))
        one = RunRecord(sc, sub, None, share, record.arch, record.versions)
        provenance = {"id": p.id, "params": p.params, "task": key, "batch_configurations": len(points)}
        out.append({"id": p.id, "status": "done", "results": write_point(root / p.id, one, provenance)})
    return out


def merged_scene(point: Point, configs: list[str], threads: int | None) -> Scene:
    d = json.loads(json.dumps(point.scene))
    if threads is not None:
        d["backend"]["threads"] = threads
    protocol_sections()[d["protocol"]["kind"]].with_configs(d, configs)
    return scene_from_dict(d, f"sweep batch of {len(configs)} points")


def write_point(folder: Path, record: RunRecord, provenance: dict) -> dict:
    """The protocol's files, then results.json (atomic, last: it is what marks the point complete)."""
    with point_lock(folder):
        done = read_complete(folder, provenance["id"])
        if done is not None:  # another try of this task wrote it meanwhile: keep that one
            return done
        record.out_dir = folder
        record.result.write(folder, record.scene)
        data = {**record.to_dict(), "sweep": provenance}
        io.write_json(folder / RESULTS, data)
        return json.loads(json.dumps(io._clean(data)))


# ------------------------------------------------------------------ one configuration out of a batch
def split_result(result, config: str, batch: set[str]):
    """The part of a merged batch's result that belongs to one configuration (the result's own ``part_for``),
    with the notes about it and those about the whole batch."""
    return result.part_for(config, _notes_for(result.notes, config, batch))


def _notes_for(notes: list[str], config: str, batch: set[str]) -> list[str]:
    """The notes about this configuration, and those about the whole batch (marked as such)."""
    out = []
    for note in notes:
        if config in note:
            out.append(note)
        elif not any(c in note for c in batch):
            out.append(f"(of the batch of {len(batch)} configurations this point ran in) {note}")
    return out


# ------------------------------------------------------------------ Taichi's kernel cache on a worker
WORKER_CACHE = "TAIGRAN_WORKER_CACHE"


def worker_cache_base() -> str:
    """``$TAIGRAN_WORKER_CACHE``, else a folder of this user in the system temp folder."""
    return os.environ.get(WORKER_CACHE) or os.path.join(tempfile.gettempdir(), f"taigran-{_user()}")


def check_worker_cache(name: str | None = None) -> str:
    """The workers' kernel cache folder (``name``: one worker's), made and probed; an InputError
    naming $TAIGRAN_WORKER_CACHE if it cannot be (under a regular file, not writable).

    Called here before a LocalCluster starts (its workers inherit this environment), so a bad
    value is one line and exit 2, not a failure of every task on every worker.
    """
    folder = os.path.join(worker_cache_base(), "ticache", *([name] if name else []))
    try:
        io.make_writable_dir(folder)
    except OSError as exc:
        shown = os.environ.get(WORKER_CACHE) or f"(unset: the default {worker_cache_base()})"
        raise InputError(
            f"${WORKER_CACHE}",
            shown,
            f"a folder the workers can write their kernel cache in ({folder}: {exc.strerror or exc})",
        ) from None
    return folder


def use_worker_cache() -> None:
    """On a Dask worker: Taichi's offline kernel cache in a folder of this worker on local disk.

    ``$TAIGRAN_WORKER_CACHE`` (a node-local folder), else the system temp folder, then one folder
    per worker name: a shared home (NFS on a cluster) is slow for many small files, and two
    processes never write one cache. Set before Taichi starts in this process (backend.init reads
    ``$TAIGRAN_CACHE_DIR`` then); a worker restarted under the same name finds its kernels again.
    A folder it cannot write is an InputError naming the variable (a worker of another machine
    has its own environment: the sweep checked only this one's).
    """
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return  # not on a Dask worker: the user's cache
    name = re.sub(r"[^\w.-]+", "_", str(worker.name)) or "worker"
    os.environ["TAIGRAN_CACHE_DIR"] = check_worker_cache(name)


def _user() -> str:
    return str(os.getuid()) if hasattr(os, "getuid") else os.environ.get("USERNAME", "user")

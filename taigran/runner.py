"""Run a scene end to end: backend, protocol, outputs. The CLI calls nothing else."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import backend, interrupts, io
from .config import Scene, load_scene, scene_from_dict
from .errors import InputError
from .observers import Attached
from .protocols import PROTOCOLS


@dataclass
class RunRecord:
    """A finished run: the resolved scene, its result, where it was written and how long it took."""

    scene: Scene
    result: object
    out_dir: Path | None
    wall_s: float
    arch: str
    versions: dict

    def to_dict(self) -> dict:
        d = self.result.to_dict()
        d.update(scene=self.scene.to_dict(), versions=self.versions, arch=self.arch, wall_s=self.wall_s)
        return d


def default_out_dir(scene: Scene) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{scene.scene.name}-{stamp}"
    out, k = base, 1
    while out.exists():
        k += 1
        out = Path(f"{base}-{k}")
    return out


def init_backend(scene: Scene) -> str:
    b = scene.backend
    backend.init(arch=b.arch, precision=b.precision, threads=b.threads or None)
    return backend.actual_arch()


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

    A run in which some systems diverged writes the others' results, then raises
    the first divergence. An existing results folder is only overwritten with ``force``.
    """
    checkpoint = None
    if resume is not None:
        if overrides or scene is not None:
            raise InputError("--resume", str(resume), "alone: the scene and its overrides come from the folder")
        scene, checkpoint = load_checkpoint(Path(resume))
        out, force = resume, True
    elif not isinstance(scene, Scene):
        scene = load_scene(scene, overrides)
    out_dir = None
    if write:
        out_dir = Path(out) if out else Path(scene.output.dir) if scene.output.dir else default_out_dir(scene)
        if (out_dir / "results.json").exists() and not force:
            raise InputError(
                "--out",
                str(out_dir),
                "a new or empty folder: it already holds results.json (use --force to overwrite)",
            )
        try:  # a folder that cannot be made should fail now, not after the run
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError("--out", str(out_dir), f"a folder that can be created ({exc.strerror})") from None
    start = time.perf_counter()
    arch = init_backend(scene)
    try:
        with interrupts.deferred():
            result = PROTOCOLS[scene.protocol.kind].run(scene, observers, resume=checkpoint)
    except interrupts.RunInterrupted as exc:
        # A checkpoint is written whenever the protocol gave one (engine state or protocol meta);
        # results.json too, partial where the protocol had finished systems, so --resume finds the scene.
        saved = write and (exc.state.get("sim") is not None or exc.state.get("meta") or "result" in exc.state)
        if saved:
            if "result" in exc.state:
                partial = RunRecord(
                    scene, exc.state["result"], None, time.perf_counter() - start, arch, backend.versions()
                )
                write_outputs(partial, out_dir)
            else:
                io.write_json(out_dir / "results.json", {"complete": False, "scene": scene.to_dict()})
            save_checkpoint(out_dir, exc.state)
        raise Interrupted(out_dir if saved else None) from None
    wall = time.perf_counter() - start
    record = RunRecord(scene, result, None, wall, arch, backend.versions())
    if write:
        write_outputs(record, out_dir)
        (out_dir / CHECKPOINT).unlink(missing_ok=True)
    error = getattr(result, "error", None)
    if error is not None:
        raise error  # after the finished systems are written
    return record


CHECKPOINT = "checkpoint.npz"


class Interrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C or SIGTERM; ``out_dir`` holds its partial results and checkpoint."""

    def __init__(self, out_dir: Path | None):
        super().__init__("interrupted")
        self.out_dir = out_dir


def save_checkpoint(out_dir: Path, state: dict) -> None:
    arrays = {f"sim_{k}": v for k, v in (state.get("sim") or {}).items()}
    meta = json.dumps(io._clean(state.get("meta") or {}))
    tmp = out_dir / f".{CHECKPOINT}.tmp.npz"
    np.savez(tmp, meta=np.array(meta), **arrays)
    os.replace(tmp, out_dir / CHECKPOINT)


def load_checkpoint(folder: Path) -> tuple[Scene, dict]:
    """The scene a folder's results were made with, and the checkpoint to continue from."""
    results, ckpt = folder / "results.json", folder / CHECKPOINT
    if not results.is_file():
        raise InputError("--resume", str(folder), "a folder written by an interrupted run (no results.json here)")
    if not ckpt.is_file():
        raise InputError(
            "--resume", str(folder), "an interrupted run's folder: this one has no checkpoint (it finished)"
        )
    data = json.loads(results.read_text())
    scene = scene_from_dict(data["scene"], str(results))
    with np.load(ckpt) as z:
        sim = {k[4:]: z[k] for k in z.files if k.startswith("sim_")}
        meta = json.loads(str(z["meta"]))
    return scene, {"sim": sim or None, "meta": meta}


def write_outputs(record: RunRecord, out_dir: Path) -> None:
    """results.json (every number, the scene, versions, timing), then the protocol's own files."""
    out_dir.mkdir(parents=True, exist_ok=True)
    record.out_dir = out_dir
    io.write_json(out_dir / "results.json", record.to_dict())
    record.result.write(out_dir, record.scene)

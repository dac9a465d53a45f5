"""Trajectories for ParaView and OVITO: an observer that writes one file per frame (``TrajectoryWriter``).

Formats (``--traj-format``):

- ``vtu`` (default): ``DIR/grains_00000.vtu, ...``, VTK XML UnstructuredGrid, one vertex cell per
  grain at z = 0, point data ``diameter``, ``type`` (0 A, 1 E, 2 I), ``end`` (0 none, 1 left,
  2 right), ``velocity``, ``force``, ``system`` and ``grain``; beside it the force network
  ``DIR/network_00000.vtu`` (VTK XML UnstructuredGrid too, the same points), one line cell per
  interacting pair whose centres are closer than ``near`` contact distances, with cell data
  ``normal_force`` (> 0 compression, < 0 tension), ``kind`` (0 contact: the pair overlaps;
  1 binding), ``force`` (on i from j), ``i``, ``j``, ``system``. ``DIR/grains.pvd`` and
  ``DIR/network.pvd`` index the frames with their times, rewritten after every frame. The arrays
  are inline base64 binary (VTK's ``format="binary"``), so VTK and ParaView, meshio, and a plain
  XML parser all read every file; the network is not PolyData (.vtp) because meshio reads none.
- ``lammps``: ``DIR/grains_00000.lammpstrj``, LAMMPS ``dump custom`` text (OVITO, ASE).
- ``xyz``: ``DIR/grains_00000.xyz``, extended XYZ (``Lattice=``, ``Properties=``; ASE, OVITO).

In the text formats ``type`` is 1 A, 2 E, 3 I (LAMMPS numbers types from 1). Every value comes
from the engine (``derivatives``, giving positions and velocities as ``positions()`` and
``velocities()`` compute them, ``forces``, and ``pair_forces``: its own pair law, through
:func:`taigran.render.bond_lines`), at full precision. During FIRE the velocities are
the engine's (the minimiser's are fictitious and not written).

Frames follow the driver: one every ``--traj-every`` steps (FIRE: iterations) and the final
state, in MD and FIRE alike, for one system (``--system K``) or the whole batch (``--traj-all``).
Each file is written under a temporary name and renamed into place, so a run killed at any
moment leaves every earlier frame, and an index listing exactly those, readable.

The ``.pvd`` times run through the whole run: the simulated time during MD, the iteration count
during FIRE (which has no physical time), each stage of a protocol starting where the one
before ended, so ParaView's time slider never goes back. A frame's own time and step are in
its field data (``time``, ``step``) and the text formats' headers.
"""

from __future__ import annotations

import argparse
import base64
import math
import os
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..physics.pair import contact_distance, minimum_image, touching
from ..render import bond_lines
from . import Attached, Progress

FORMATS = ("vtu", "lammps", "xyz")
DEFAULT_TRAJ_EVERY = 1000
DEFAULT_NEAR = 1.2  # the network's range in contact distances: touching pairs and those just apart
GRAINS = "grains_{:05d}"
NETWORK = "network_{:05d}"
SUFFIX = {"vtu": ".vtu", "lammps": ".lammpstrj", "xyz": ".xyz"}
CONTACT, BINDING = 0, 1
VTK_VERTEX, VTK_LINE = 1, 3


@dataclass
class Frame:
    """What one frame holds: M grains (one system, or the batch's systems one after another)."""

    step: int  # MD steps or FIRE iterations of the furthest system written
    time: float  # simulated time of that system
    unit: str  # "step" or "iteration"
    positions: np.ndarray  # (M, 2)
    velocities: np.ndarray  # (M, 2)
    forces: np.ndarray  # (M, 2)
    diameters: np.ndarray  # (M,)
    types: np.ndarray  # (M,) taigran's codes 0 A, 1 E, 2 I
    ends: np.ndarray  # (M,)
    system: np.ndarray  # (M,)
    grain: np.ndarray  # (M,) index within its system
    i: np.ndarray  # (P,) pair ends, indices into the M grains
    j: np.ndarray
    normal: np.ndarray  # (P,) normal force, > 0 compression
    pair_force: np.ndarray  # (P, 2) force on i from j
    kind: np.ndarray  # (P,) CONTACT or BINDING
    # Where the grains turn (a tangential law): each one's angle (counter-clockwise from its start) and angular
    # velocity, written as point data / columns; None where they do not, and the files are as without friction.
    angles: np.ndarray | None = None  # (M,)
    omega: np.ndarray | None = None  # (M,)


# ------------------------------------------------------------------ reading the engine
def grain_constants(sim) -> dict:
    """What does not change while an engine runs: diameters, types and end flags, (B, N) each."""
    g = sim.st.get_grains()
    return {"diam": g["diam"].astype(float), "types": g["gtype"], "ends": g["end"]}


def read_frame(sim, systems: list[int], progress: Progress | None = None, near: float = DEFAULT_NEAR,
               constants: dict | None = None) -> Frame:  # fmt: skip
    """The listed systems of ``sim`` at its current state, from the engine's own accessors.

    ``constants``: ``grain_constants(sim)`` kept from an earlier frame (each Taichi transfer costs
    about 0.15 ms, which is most of a small system's frame).
    """
    N = sim.N
    # Positions and velocities in one transfer, as positions() / velocities() compute them (not derivatives():
    # it would start an integrator a FIRE run has left to start, for r_2..r_5 a frame does not show).
    r = sim.st.get_r().astype(float)
    pos, vel, frc = r[0], r[1] / sim.dts[:, None, None], sim.forces()
    c = constants if constants is not None else grain_constants(sim)
    diam, types, ends = c["diam"], c["types"], c["ends"]
    engine_steps = np.asarray(sim.steps)
    steps = np.asarray(progress.steps) if progress is not None and progress.steps is not None else engine_steps
    own = engine_steps * np.asarray(sim.dts)
    furthest = max(systems, key=lambda b: (int(steps[b]), float(own[b])))
    # Pair ends become rows of the frame: system systems[k] starts at row k N.
    pairs = [_network(pos[b], diam[b], sim.pair_forces(b), near, k * N, _box_of(sim, b)) for k, b in enumerate(systems)]
    cat = np.concatenate
    return Frame(
        step=int(steps[furthest]),
        time=float(own[furthest]),
        unit=progress.unit if progress is not None else "step",
        positions=cat([pos[b] for b in systems]),
        velocities=cat([vel[b] for b in systems]),
        forces=cat([frc[b] for b in systems]),
        diameters=cat([diam[b] for b in systems]),
        types=cat([types[b] for b in systems]).astype(np.int32),
        ends=cat([ends[b] for b in systems]).astype(np.int32),
        system=np.repeat(np.asarray(systems, np.int32), N),
        grain=np.tile(np.arange(N, dtype=np.int32), len(systems)),
        i=cat([p["i"] for p in pairs]).astype(np.int64),
        j=cat([p["j"] for p in pairs]).astype(np.int64),
        normal=cat([p["normal"] for p in pairs]).astype(float),
        pair_force=cat([p["pair_force"] for p in pairs]).reshape(-1, 2),
        kind=cat([p["kind"] for p in pairs]).astype(np.int32),
        **_turning(sim, systems),
    )


def _turning(sim, systems: list[int]) -> dict:
    """The frame's angles and angular velocities where the engine's grains turn, else nothing."""
    if not getattr(sim, "law", None) or not sim.law.rotating:
        return {}
    angles, omega = sim.angles(), sim.angular_velocities()
    return {
        "angles": np.concatenate([angles[b] for b in systems]),
        "omega": np.concatenate([omega[b] for b in systems]),
    }


def _box_of(sim, b: int):
    """System b's periodic box (SystemSpec.box), None without one."""
    systems = getattr(sim, "systems", None)
    return None if systems is None else getattr(systems[b], "box", None)


def _network(pos: np.ndarray, diam: np.ndarray, pairs, near: float, first: int, box=None) -> dict:
    """One system's pairs within ``near`` contact distances: bond_lines on the engine's pair forces (through the
    nearest image along a periodic axis)."""
    ij, f = pairs
    i, j, normal = bond_lines(pos, diam, ij, f, near, box)
    # The vector force of each kept pair, looked up by its (i, j) among the engine's pairs (unique;
    # the layouts list them in order, which spares the sort: 80 ms of a 10^5-grain frame).
    key = ij[:, 0] * len(pos) + ij[:, 1]
    order = None if np.all(key[1:] > key[:-1]) else np.argsort(key, kind="stable")
    at = np.searchsorted(key if order is None else key[order], i * len(pos) + j)
    at = at if order is None else order[at]
    dist = np.linalg.norm(minimum_image(pos[i] - pos[j], box), axis=1)
    kind = np.where(touching(dist, contact_distance(diam[i], diam[j])), CONTACT, BINDING)
    return {"i": i + first, "j": j + first, "normal": normal, "pair_force": f[at].reshape(-1, 2), "kind": kind}


# ------------------------------------------------------------------ writing, each file atomically
def _replace_into(tmp: str | os.PathLike, final: Path) -> Path:
    """Rename a finished temporary file into place (atomic on one file system)."""
    os.replace(tmp, final)
    return final


def _xyz3(a: np.ndarray) -> np.ndarray:
    """(M, 2) vectors as (M, 3) with z = 0, C order: the interleaved layout VTK reads."""
    out = np.zeros((len(a), 3))
    out[:, :2] = a
    return out


# The VTK XML files carry their arrays inline, format="binary": each DataArray's text is the base64
# of one stream, a UInt64 byte count (header_type) then the array's little-endian bytes, as VTK's own
# writer lays out uncompressed data. VTK and ParaView read it, and so do meshio and any XML parser
# (raw appended data, the other binary layout, is not well-formed XML: neither could read it).
# base64 costs 4/3 of the raw bytes.
_VTK_TYPES = {"float64": "Float64", "int32": "Int32", "int64": "Int64", "uint8": "UInt8"}


def _data_array(fh, name: str, a: np.ndarray, tuples: bool = False) -> None:
    """One DataArray element with its data inline, into a file open in binary mode (``tuples``: with
    ``NumberOfTuples``, without which VTK reads a field-data array as empty)."""
    a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
    comps = a.shape[1] if a.ndim == 2 else 1
    n = f' NumberOfTuples="{len(a)}"' if tuples else ""
    fh.write(f'<DataArray type="{_VTK_TYPES[a.dtype.name]}" Name="{name}" NumberOfComponents="{comps}"{n} '
             'format="binary">'.encode())  # fmt: skip
    fh.write(base64.b64encode(np.array(a.nbytes, "<u8").tobytes() + a.tobytes()))  # bytes: no str round trip
    fh.write(b"</DataArray>\n")


def _field_data(frame: Frame) -> list[tuple[str, np.ndarray]]:
    return [("time", np.array([frame.time])), ("step", np.array([frame.step], np.int64))]


def _points(frame: Frame) -> list[tuple[str, np.ndarray]]:
    return [("points", _xyz3(frame.positions))]


def write_vtu(path: Path, frame: Frame) -> Path:
    """The grains as a VTK XML UnstructuredGrid of vertex cells (inline base64 binary data)."""
    M = len(frame.positions)
    cells = [
        ("connectivity", np.arange(M, dtype=np.int64)),
        ("offsets", np.arange(1, M + 1, dtype=np.int64)),
        ("types", np.full(M, VTK_VERTEX, np.uint8)),
    ]
    point_data = [
        ("diameter", frame.diameters.astype(float)),
        ("type", frame.types.astype(np.int32)),
        ("end", frame.ends.astype(np.int32)),
        ("velocity", _xyz3(frame.velocities)),
        ("force", _xyz3(frame.forces)),
        ("system", frame.system.astype(np.int32)),
        ("grain", frame.grain.astype(np.int32)),
    ]
    if frame.omega is not None:
        point_data += [("angle", frame.angles.astype(float)), ("angular_velocity", _xyz3_z(frame.omega))]
    sections = [("Points", _points(frame)), ("Cells", cells), ("PointData", point_data)]
    return _write_vtk_xml(path, frame, M, sections)


def write_network(path: Path, frame: Frame) -> Path:
    """The force network as a VTK XML UnstructuredGrid: the frame's grains as points, one line cell
    per pair. An UnstructuredGrid rather than PolyData (.vtp): meshio reads no PolyData at all, and
    VTK, ParaView and meshio all read this (ParaView's Tube filter wants Extract Surface first)."""
    P = len(frame.i)
    cells = [
        ("connectivity", np.column_stack([frame.i, frame.j]).astype(np.int64).ravel()),
        ("offsets", np.arange(2, 2 * P + 1, 2, dtype=np.int64)),
        ("types", np.full(P, VTK_LINE, np.uint8)),
    ]
    cell_data = [
        ("normal_force", frame.normal.astype(float)),
        ("kind", frame.kind.astype(np.int32)),
        ("force", _xyz3(frame.pair_force)),
        ("i", frame.grain[frame.i].astype(np.int32)),
        ("j", frame.grain[frame.j].astype(np.int32)),
        ("system", frame.system[frame.i].astype(np.int32)),
    ]
    sections = [("Points", _points(frame)), ("Cells", cells), ("CellData", cell_data)]
    return _write_vtk_xml(path, frame, P, sections)


def _write_vtk_xml(path: Path, frame: Frame, ncells: int, sections: list[tuple[str, list]]) -> Path:
    """One VTK XML UnstructuredGrid: the frame's field data, then one piece of ``sections`` (element
    name, named arrays), every array inline; written aside, then moved into place."""
    tmp = path.parent / f".{path.stem}.tmp"
    with open(tmp, "wb") as fh:
        fh.write(b'<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
                 b'header_type="UInt64">\n<UnstructuredGrid>\n<FieldData>\n')  # fmt: skip
        for name, a in _field_data(frame):  # before the piece, where VTK's own writer puts it
            _data_array(fh, name, a, tuples=True)
        fh.write(f'</FieldData>\n<Piece NumberOfPoints="{len(frame.positions)}" NumberOfCells="{ncells}">\n'.encode())
        for element, arrays in sections:
            fh.write(f"<{element}>\n".encode())
            for name, a in arrays:
                _data_array(fh, name, a)
            fh.write(f"</{element}>\n".encode())
        fh.write(b"</Piece>\n</UnstructuredGrid>\n</VTKFile>\n")
    return _replace_into(tmp, path)


def write_pvd(path: Path, entries: list[tuple[float, str]]) -> Path:
    """A ParaView collection: ``entries`` are (time, file name in the same folder), written whole
    under a temporary name and renamed, so the index on disk is always a complete one.

    Rewritten after every frame, it costs O(frames): 21-28 ms at 10^4 frames on the 2-core machine.
    The entries are added with pyevtk's XML writer directly: ``VtkGroup.addFile`` takes a path
    and computes its relative path anew for each entry, three quarters of the time at 10^4 frames.
    """
    from pyevtk.vtk import VtkGroup

    tmp = path.parent / f".{path.stem}.tmp"
    g = VtkGroup(str(tmp))
    for t, name in entries:  # the attributes VtkGroup.addFile writes, in its order
        g.xml.openElement("DataSet")
        g.xml.addAttributes(timestep=repr(float(t)), group="", part="0", file=name, name="")
        g.xml.closeElement()
    g.save()
    return _replace_into(f"{tmp}.pvd", path)


def _box(frame: Frame) -> np.ndarray:
    """A box around every grain with a radius to spare, z from -r to r: [[lo, hi] x 3]."""
    r = float(frame.diameters.max()) / 2 if len(frame.diameters) else 0.5
    lo, hi = frame.positions.min(axis=0) - r, frame.positions.max(axis=0) + r
    return np.array([[lo[0], hi[0]], [lo[1], hi[1]], [-r, r]])


def _ids(frame: Frame) -> np.ndarray:
    """Particle ids from 1, unique in the frame: system s, grain g of N is s N + g + 1."""
    n = int(frame.grain.max()) + 1 if len(frame.grain) else 1
    return frame.system.astype(np.int64) * n + frame.grain + 1


def _xyz3_z(a: np.ndarray) -> np.ndarray:
    """A z component (an angular velocity in the plane) as x, y, z triples."""
    out = np.zeros((len(a), 3))
    out[:, 2] = a
    return out


def _text_columns(frame: Frame) -> np.ndarray:
    M = len(frame.positions)
    zero = np.zeros(M)
    turning = [] if frame.omega is None else [_xyz3_z(frame.omega), frame.angles]
    return np.column_stack(
        [
            frame.positions,
            zero,
            frame.diameters / 2,
            frame.velocities,
            zero,
            frame.forces,
            zero,
            *turning,
        ]
    )


def _write_text(path: Path, header: str, ints: list[np.ndarray], floats: np.ndarray, after: list[np.ndarray]) -> Path:
    """Rows of integers, floats at full precision (%.17g round-trips a double), integers; atomically."""
    M = len(floats)
    row = " ".join(["%d"] * len(ints) + ["%.17g"] * floats.shape[1] + ["%d"] * len(after))
    table = np.empty((M, len(ints) + floats.shape[1] + len(after)), dtype=object)
    for k, col in enumerate(ints):
        table[:, k] = col.astype(np.int64)
    table[:, len(ints) : len(ints) + floats.shape[1]] = floats
    for k, col in enumerate(after):
        table[:, len(ints) + floats.shape[1] + k] = col.astype(np.int64)
    tmp = path.parent / f".{path.name}.tmp"
    with open(tmp, "w") as fh:
        fh.write(header)
        if M:
            fh.write(("\n".join([row] * M) % tuple(table.ravel())) + "\n")
    return _replace_into(tmp, path)


def write_lammps(path: Path, frame: Frame) -> Path:
    """LAMMPS ``dump custom`` text of one frame (OVITO and ASE read it).

    ``vz`` and ``fz`` are written (as 0) beside the brief's 2-D columns because ASE reads
    velocities and forces only as whole x, y, z triples; ``i_end`` and ``i_system`` are LAMMPS
    custom integer properties (OVITO shows them by name, ASE keeps them as arrays).
    """
    box = _box(frame)
    header = (
        f"ITEM: TIMESTEP\n{frame.step}\nITEM: NUMBER OF ATOMS\n{len(frame.positions)}\n"
        "ITEM: BOX BOUNDS ff ff ff\n"
        + "".join(f"{float(lo)!r} {float(hi)!r}\n" for lo, hi in box)
        + "ITEM: ATOMS id type "
        "x y z radius vx vy vz fx fy fz"
        + (" omegax omegay omegaz d_angle" if frame.omega is not None else "")
        + " i_end i_system\n"
    )
    return _write_text(path, header, [_ids(frame), frame.types + 1], _text_columns(frame), [frame.ends, frame.system])


def write_xyz(path: Path, frame: Frame) -> Path:
    """Extended XYZ of one frame (ASE and OVITO read it): a box as ``Lattice``/``Origin``, no periodicity."""
    box = _box(frame)
    size = box[:, 1] - box[:, 0]
    lattice = " ".join(repr(float(v)) for v in np.diag(size).ravel())
    origin = " ".join(repr(float(v)) for v in box[:, 0])
    turning = ":omega:R:3:angle:R:1" if frame.omega is not None else ""
    props = f"id:I:1:type:I:1:pos:R:3:radius:R:1:velo:R:3:forces:R:3{turning}:end:I:1:system:I:1"
    header = (
        f'{len(frame.positions)}\nLattice="{lattice}" Origin="{origin}" Properties={props} '
        f'Time={frame.time!r} step={frame.step} unit={frame.unit} pbc="F F F"\n'
    )
    cols = _text_columns(frame)
    return _write_text(path, header, [_ids(frame), frame.types + 1], cols, [frame.ends, frame.system])


# ------------------------------------------------------------------ the observer
class TrajectoryWriter:
    """Writes a frame of one system (``system=K``) or of every system (``system=None``) per call.

    A call where the written systems have taken no step (or FIRE iteration) since the last frame
    writes nothing. ``paths`` lists the grain files written, ``times`` their .pvd times.
    """

    def __init__(self, directory: str | os.PathLike, fmt: str = "vtu", system: int | None = 0,
                 near: float = DEFAULT_NEAR):  # fmt: skip
        self.directory = Path(directory)
        self.fmt = parse_traj_format(fmt)
        self.system = None if system is None else int(system)
        self.near = parse_traj_range(near)
        self.paths: list[Path] = []
        self.networks: list[Path] = []
        self.times: list[float] = []
        self._last = None  # (label, unit, step) of the last frame
        self._stage = None  # (label, unit) of the last frame's stage
        self._offset = 0.0  # where this stage's clock starts on the series' clock
        self._clock = 0.0  # the last frame's own clock (time in MD, iterations in FIRE)
        self._constants = (None, None)  # (a weak reference to the engine, its grain_constants)
        self.created: list[Path] = []  # folders the CLI's check made for this writer

    def _systems(self, sim) -> list[int]:
        if self.system is None:
            return list(range(sim.B))
        # A stage with fewer systems than the run's main batch (the strain scene's rest-length settle has one
        # per configuration) is not drawn: --system is checked against the main batch before the run.
        return [self.system] if 0 <= self.system < sim.B else []

    def _moved(self, sim, systems: list[int], progress: Progress | None) -> bool:
        steps = progress.steps if progress is not None and progress.steps is not None else sim.steps
        key = (getattr(progress, "label", ""), getattr(progress, "unit", "step"), max(int(steps[b]) for b in systems))
        if key == self._last:
            return False
        self._last = key
        return True

    def _grain_constants(self, sim) -> dict:
        """The engine's grain constants, read again only for a new engine (a protocol's next stage)."""
        ref, constants = self._constants
        if ref is None or ref() is not sim:
            constants = grain_constants(sim)
            self._constants = (weakref.ref(sim), constants)  # weak: an engine a stage has done with can go
        return constants

    def _series_time(self, frame: Frame, label: str) -> float:
        """This frame's place on the series' clock: the stage's own clock plus where the stage began."""
        clock = frame.time if frame.unit == "step" else float(frame.step)
        stage = (label, frame.unit)
        if self.times and (stage != self._stage or clock < self._clock):
            self._offset = self.times[-1]  # a new stage (or a clock that went back) starts where the last ended
        self._stage, self._clock = stage, clock
        t = self._offset + clock
        if self.times and t <= self.times[-1]:  # a stage whose first frame is at its own time 0
            t = math.nextafter(self.times[-1], math.inf)
        return t

    def __call__(self, sim, progress: Progress | None = None) -> None:
        systems = self._systems(sim)
        if not systems or not self._moved(sim, systems, progress):
            return
        frame = read_frame(sim, systems, progress, self.near, self._grain_constants(sim))
        self.directory.mkdir(parents=True, exist_ok=True)
        k = len(self.paths)
        t = self._series_time(frame, getattr(progress, "label", ""))
        path = self.directory / (GRAINS.format(k) + SUFFIX[self.fmt])
        if self.fmt == "vtu":
            write_vtu(path, frame)
            self.networks.append(write_network(self.directory / (NETWORK.format(k) + ".vtu"), frame))
        elif self.fmt == "lammps":
            write_lammps(path, frame)
        else:
            write_xyz(path, frame)
        self.paths.append(path)
        self.times.append(t)
        if self.fmt == "vtu":  # the index lists exactly the frames on disk, whenever the run stops
            write_pvd(self.directory / "grains.pvd", list(zip(self.times, [p.name for p in self.paths], strict=True)))
            write_pvd(
                self.directory / "network.pvd", list(zip(self.times, [p.name for p in self.networks], strict=True))
            )

    def finish(self) -> None:
        """Nothing is held open between frames. A run that wrote no frame (refused or stopped before
        its first) leaves no folder behind that the flags' check made for it."""
        if not self.paths and self.created:
            from ..runner import remove_empty_dirs

            remove_empty_dirs(self.created)
            self.created = []

    close = finish


# ------------------------------------------------------------------ the CLI
def add_trajectory_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the trajectory flags (--traj, --traj-every, --traj-format, --traj-all, --traj-range)."""
    g = parser.add_argument_group("trajectories for ParaView and OVITO (nothing is written unless --traj is given)")
    g.add_argument(
        "--traj",
        metavar="DIR",
        help="write a trajectory into DIR (a new or empty folder): one file per frame, for system --system K "
        "(default 0) or, with --traj-all, the whole batch",
    )
    g.add_argument(
        "--traj-every",
        metavar="M",
        type=int,
        default=DEFAULT_TRAJ_EVERY,
        help=f"steps (FIRE: iterations) between frames, plus one of the final state (default {DEFAULT_TRAJ_EVERY})",
    )
    g.add_argument(
        "--traj-format",
        metavar="FMT",
        default="vtu",
        help="vtu (default: VTK .vtu frames and force network with .pvd indexes, for ParaView, VTK and meshio), "
        "lammps (LAMMPS dump custom text, for OVITO) or xyz (extended XYZ, for ASE and OVITO)",
    )
    g.add_argument(
        "--traj-all",
        action="store_true",
        help="write every system of the batch in each frame (point data 'system' tells them apart) "
        "instead of the one --system K names",
    )
    g.add_argument(
        "--traj-range",
        metavar="X",
        default=DEFAULT_NEAR,
        help="vtu: the force network has the interacting pairs whose centres are closer than X contact "
        f"distances (default {DEFAULT_NEAR}; inf: every interacting pair)",
    )


def parse_traj_format(value) -> str:
    """--traj-format: one of FORMATS (any case)."""
    if not isinstance(value, str) or value.strip().lower() not in FORMATS:
        raise InputError("--traj-format", value, "one of " + ", ".join(FORMATS))
    return value.strip().lower()


def parse_traj_range(value) -> float:
    """--traj-range: a number > 0 of contact distances (inf allowed)."""
    valid = "a number > 0 of contact distances (inf: every interacting pair)"
    if isinstance(value, bool):
        raise InputError("--traj-range", value, valid)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError("--traj-range", value, valid) from None
    if math.isnan(x) or x <= 0:
        raise InputError("--traj-range", value, valid)
    return x


def _check_folder(directory: Path) -> list[Path]:
    """Make DIR and write in it now, so an unwritable folder stops the run before it starts;
    refuse one that holds an earlier trajectory (its frames would mix with this run's).
    Returns the folders it made, outermost first (``finish`` removes them if still empty)."""
    from ..runner import make_dirs, os_error_reason, probe_writable, remove_empty_dirs

    if directory.exists() and not directory.is_dir():
        raise InputError("--traj", str(directory), "a folder (this path is a file)")
    created: list[Path] = []
    try:
        created = make_dirs(directory)
        probe_writable(directory)
    except OSError as exc:
        remove_empty_dirs(created)
        why = os_error_reason(exc)
        raise InputError("--traj", str(directory), f"a folder taigran can create and write ({why})") from None
    earlier = sorted(p.name for p in directory.iterdir() if p.name.startswith(("grains", "network")))
    if earlier:
        raise InputError(
            "--traj", str(directory), f"a new or empty folder: it holds an earlier trajectory ({earlier[0]})"
        )
    return created


def trajectory_from_args(args, systems: int | None = None) -> list[Attached]:
    """The trajectory observer the flags ask for; an empty list without --traj.

    Every flag is checked here, before any simulation (InputError: the CLI exits with status 2),
    whether or not --traj is given. ``systems``, the batch size where it is known before the run,
    bounds ``--system``; where it is not (a resume), the first frame checks it.
    """
    directory = getattr(args, "traj", None)
    every = getattr(args, "traj_every", DEFAULT_TRAJ_EVERY)
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise InputError("--traj-every", every, "a whole number of steps >= 1")
    fmt = parse_traj_format(getattr(args, "traj_format", "vtu"))
    near = parse_traj_range(getattr(args, "traj_range", DEFAULT_NEAR))
    every_system = bool(getattr(args, "traj_all", False))
    if not directory:
        if every_system:
            raise InputError("--traj-all", True, "used together with --traj DIR")
        return []
    system = getattr(args, "system", 0)
    if not every_system:
        if isinstance(system, bool) or not isinstance(system, (int, np.integer)) or system < 0:
            raise InputError("--system", system, "a system index >= 0 (0 is the first system of the batch)")
        if systems is not None and system >= systems:
            raise InputError("--system", system, f"a system index from 0 to {systems - 1} (this run has {systems})")
    created = _check_folder(Path(directory))
    writer = TrajectoryWriter(directory, fmt, None if every_system else int(system), near)
    writer.created = created
    return [Attached(writer, int(every))]


__all__ = [
    "FORMATS",
    "Frame",
    "TrajectoryWriter",
    "add_trajectory_arguments",
    "parse_traj_format",
    "parse_traj_range",
    "grain_constants",
    "read_frame",
    "trajectory_from_args",
    "write_lammps",
    "write_network",
    "write_pvd",
    "write_vtu",
    "write_xyz",
]

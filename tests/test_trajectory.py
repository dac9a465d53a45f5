"""Trajectories: every format read back by an independent reader finds the engine's state.

meshio reads the .vtu frames and force networks, ASE the LAMMPS dump and the extended XYZ; the
.vtu files and the .pvd indexes are read here with the standard library's XML parser too, and by
VTK itself where the ``vtk`` package is installed. A recorder attached beside the
writer keeps the engine's own arrays at every frame, so every frame is checked, not only the last.
"""

from __future__ import annotations

import argparse
import base64
import gc
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import taigran
from taigran import protocols
from taigran.errors import InputError
from taigran.observers import Attached
from taigran.observers import trajectory as traj

meshio = pytest.importorskip("meshio")
ase_io = pytest.importorskip("ase.io")

TOL = 1e-12
EVERY = 100
STEPS = 300


def _sim(strains=(0.0, 0.01)):
    scene = taigran.load_scene(
        "strain", ['assembly.config="000 10 100 10 000 00"', f"protocol.strains={list(strains)}"]
    )
    _, specs = protocols.strain_systems(scene)
    return taigran.Simulation(specs, dt=1e-3)


class Recorder:
    """The engine's own arrays at each call (attached after the writers, at the same interval) where
    the batch moved: the driver calls observers once more when the last systems stop, at the same step."""

    def __init__(self):
        self.frames = []
        self._last = None

    def __call__(self, sim, progress=None):
        if (progress.label, progress.step) == self._last:
            return
        self._last = (progress.label, progress.step)
        ij = [sim.pair_forces(b) for b in range(sim.B)]
        self.frames.append(
            {
                "x": sim.positions(),
                "v": sim.velocities(),
                "f": sim.forces(),
                "types": sim.st.gtype.to_numpy(),
                "ends": sim.st.end.to_numpy(),
                "diam": sim.st.diam.to_numpy(),
                "pairs": ij,
                "time": sim.steps * sim.dts,
                "steps": None if progress is None else np.array(progress.steps),
            }
        )


@pytest.fixture(autouse=True)
def _release_engines():
    """Hand each test's engines back at its end: an engine's State (and the kernels compiled for it)
    is reused only from an engine that is gone (engine.state.acquire_state), and a cold kernel cache
    compiles them afresh for every State (seconds each)."""
    yield
    gc.collect()


@pytest.fixture(scope="module")
def md(tmp_path_factory):
    """One MD run of two 15-grain strips, written in every format (system 1), and the whole batch as vtu.
    The engine itself is not kept (see _release_engines): its final derivatives are."""
    root = tmp_path_factory.mktemp("md")
    sim = _sim()
    writers = {fmt: traj.TrajectoryWriter(root / fmt, fmt, system=1) for fmt in traj.FORMATS}
    writers["all"] = traj.TrajectoryWriter(root / "all", "vtu", system=None, near=float("inf"))
    rec = Recorder()
    protocols.drive(sim, STEPS, observers=[Attached(w, EVERY) for w in writers.values()] + [Attached(rec, EVERY)])
    final = sim.derivatives()
    del sim
    gc.collect()
    return final, writers, rec


@pytest.fixture(scope="module")
def fire(tmp_path_factory):
    """A FIRE minimisation of two strained strips, a vtu frame of the first every 20 iterations."""
    root = tmp_path_factory.mktemp("fire")
    sim = _sim(strains=(0.01, 0.02))
    minimiser = taigran.Fire(sim, dt_start=1e-2, dt_max=0.03, force_tol=1e-6)
    w = traj.TrajectoryWriter(root / "vtu", "vtu", system=0)
    rec = Recorder()
    protocols.drive(minimiser, 100_000, observers=[Attached(w, 20), Attached(rec, 20)], label="FIRE")
    done = {"iterations": minimiser.iterations.copy(), "converged": minimiser.converged.copy(),
            "positions": sim.positions()}  # fmt: skip
    del sim, minimiser
    gc.collect()
    return done, w, rec


# ------------------------------------------------------------------ independent readers
def read_vtk_xml(path: Path) -> dict:
    """A VTK XML file with inline binary data, by the standard library's XML parser and the VTK file
    format's rules (base64 of a UInt64 byte count, then the bytes): {section/name: array}, vectors
    as (n, components)."""
    root = ET.parse(path).getroot()
    assert root.get("header_type") == "UInt64" and root.get("byte_order") == "LittleEndian"
    dtypes = {"Float64": "<f8", "Int32": "<i4", "Int64": "<i8", "UInt8": "u1"}
    out = {}
    for parent in root.iter():
        for arr in parent.findall("DataArray"):
            assert arr.get("format") == "binary"
            data = base64.b64decode(arr.text)
            (size,) = struct.unpack("<Q", data[:8])
            assert len(data) == 8 + size
            a = np.frombuffer(data[8:], dtype=dtypes[arr.get("type")])
            comps = int(arr.get("NumberOfComponents", "1"))
            out[f"{parent.tag}/{arr.get('Name')}"] = a.reshape(-1, comps) if comps > 1 else a
    out["piece"] = root.find(".//Piece").attrib
    return out


def read_pvd(path: Path) -> list[tuple[float, str]]:
    root = ET.parse(path).getroot()
    assert root.get("type") == "Collection"
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


def lammps_velocity_factor() -> float:
    """ASE converts a dump's velocities from LAMMPS metal units to its own; this is the factor."""
    from ase.calculators.lammps import convert

    return float(convert(1.0, "velocity", "metal", "ASE"))


# ------------------------------------------------------------------ MD: every format, every frame
def test_md_writes_one_frame_per_interval_in_every_format(md):
    _, writers, rec = md
    assert len(rec.frames) == STEPS // EVERY
    for fmt, w in writers.items():
        assert [p.name for p in w.paths] == [f"grains_{k:05d}{traj.SUFFIX[w.fmt]}" for k in range(3)], fmt
        assert not list(w.directory.glob(".*")), "no temporary file is left behind"


def test_vtu_frames_read_by_meshio_hold_the_engine_state(md):
    _, writers, rec = md
    for path, r in zip(writers["vtu"].paths, rec.frames, strict=True):
        m = meshio.read(path)
        K = 1
        assert m.cells[0].type == "vertex" and len(m.cells[0].data) == 15
        assert np.all(m.points[:, 2] == 0)
        np.testing.assert_allclose(m.points[:, :2], r["x"][K], rtol=0, atol=TOL)
        pd = {k: np.asarray(v).reshape(len(m.points), -1) for k, v in m.point_data.items()}
        np.testing.assert_allclose(pd["velocity"][:, :2], r["v"][K], rtol=0, atol=TOL)
        np.testing.assert_allclose(pd["force"][:, :2], r["f"][K], rtol=0, atol=TOL)
        assert np.all(pd["velocity"][:, 2] == 0) and np.all(pd["force"][:, 2] == 0)
        np.testing.assert_array_equal(pd["type"].ravel(), r["types"][K])
        np.testing.assert_array_equal(pd["end"].ravel(), r["ends"][K])
        np.testing.assert_allclose(pd["diameter"].ravel(), r["diam"][K], rtol=0, atol=TOL)
        np.testing.assert_array_equal(pd["system"].ravel(), K)
        assert float(np.ravel(m.field_data["time"])[0]) == pytest.approx(r["time"][K], abs=TOL)


def test_the_pvd_lists_every_frame_with_its_time(md):
    _, writers, rec = md
    w = writers["vtu"]
    for name, files in (("grains.pvd", w.paths), ("network.pvd", w.networks)):
        entries = read_pvd(w.directory / name)
        assert [f for _, f in entries] == [p.name for p in files]
        np.testing.assert_allclose([t for t, _ in entries], [r["time"][1] for r in rec.frames], rtol=0, atol=TOL)
    assert [t for t, _ in read_pvd(w.directory / "grains.pvd")] == pytest.approx([0.1, 0.2, 0.3], abs=TOL)


def test_the_force_network_has_the_pairs_the_engine_reports(md):
    _, writers, rec = md
    w = writers["vtu"]
    for path, r in zip(w.networks, rec.frames, strict=True):
        net = read_vtk_xml(path)
        K = 1
        x, D = r["x"][K], r["diam"][K]
        ij, f = r["pairs"][K]
        dist = np.linalg.norm(x[ij[:, 0]] - x[ij[:, 1]], axis=1)
        near = dist < traj.DEFAULT_NEAR * 0.5 * (D[ij[:, 0]] + D[ij[:, 1]])
        lines = net["Cells/connectivity"].reshape(-1, 2)
        assert int(net["piece"]["NumberOfCells"]) == len(lines) == near.sum() > 0
        np.testing.assert_array_equal(lines, ij[near])
        np.testing.assert_array_equal(net["Cells/types"], traj.VTK_LINE)
        m = meshio.read(path)  # meshio reads the network too: one line cell per pair, the same numbers
        assert [c.type for c in m.cells] == ["line"]
        np.testing.assert_array_equal(m.cells[0].data, ij[near])
        np.testing.assert_allclose(m.cell_data["force"][0][:, :2], f[near], rtol=0, atol=TOL)
        np.testing.assert_array_equal(net["CellData/i"], ij[near, 0])
        np.testing.assert_array_equal(net["CellData/j"], ij[near, 1])
        np.testing.assert_allclose(net["Points/points"][:, :2], x, rtol=0, atol=TOL)
        np.testing.assert_allclose(net["CellData/force"][:, :2], f[near], rtol=0, atol=TOL)
        rij = x[ij[near, 0]] - x[ij[near, 1]]
        normal = np.einsum("pk,pk->p", f[near], rij) / dist[near]
        np.testing.assert_allclose(net["CellData/normal_force"], normal, rtol=0, atol=TOL)
        np.testing.assert_array_equal(net["CellData/kind"], np.where(dist[near] < D[0], traj.CONTACT, traj.BINDING))
        assert set(np.unique(net["CellData/kind"])) == {traj.CONTACT, traj.BINDING}  # the strip has both


def test_every_system_of_the_batch_in_one_frame(md):
    _, writers, rec = md
    w, r = writers["all"], rec.frames[-1]
    m = meshio.read(w.paths[-1])
    system = np.asarray(m.point_data["system"]).ravel()
    np.testing.assert_array_equal(system, np.repeat([0, 1], 15))
    np.testing.assert_allclose(m.points[:, :2], r["x"].reshape(-1, 2), rtol=0, atol=TOL)
    net = read_vtk_xml(w.networks[-1])
    every = sum(len(p[0]) for p in r["pairs"])  # near = inf: every interacting pair of both systems
    assert len(net["CellData/normal_force"]) == every
    lines = net["Cells/connectivity"].reshape(-1, 2)
    np.testing.assert_array_equal(lines, np.concatenate([p[0] + 15 * b for b, p in enumerate(r["pairs"])]))
    np.testing.assert_array_equal(net["CellData/system"], np.repeat([0, 1], [len(p[0]) for p in r["pairs"]]))


def test_lammps_dump_read_by_ase_holds_the_engine_state(md):
    _, writers, rec = md
    factor = lammps_velocity_factor()
    for path, r in zip(writers["lammps"].paths, rec.frames, strict=True):
        text = path.read_text()
        assert "ITEM: ATOMS id type x y z radius vx vy vz fx fy fz i_end i_system" in text
        atoms = ase_io.read(path, format="lammps-dump-text")
        np.testing.assert_allclose(atoms.positions[:, :2], r["x"][1], rtol=0, atol=TOL)
        np.testing.assert_allclose(atoms.get_velocities()[:, :2] / factor, r["v"][1], rtol=0, atol=TOL)
        np.testing.assert_allclose(atoms.get_forces()[:, :2], r["f"][1], rtol=0, atol=TOL)
        np.testing.assert_array_equal(atoms.arrays["type"], r["types"][1] + 1)
        np.testing.assert_array_equal(atoms.arrays["i_end"], r["ends"][1])
        np.testing.assert_array_equal(atoms.arrays["i_system"], 1)
        radius = np.loadtxt(text.splitlines()[9:], usecols=5)
        np.testing.assert_allclose(radius, r["diam"][1] / 2, rtol=0, atol=TOL)
        assert text.splitlines()[1] == str(int(r["steps"][1]))


def test_extended_xyz_read_by_ase_holds_the_engine_state(md):
    _, writers, rec = md
    for path, r in zip(writers["xyz"].paths, rec.frames, strict=True):
        atoms = ase_io.read(path, format="extxyz")
        np.testing.assert_allclose(atoms.positions[:, :2], r["x"][1], rtol=0, atol=TOL)
        np.testing.assert_allclose(atoms.arrays["velo"][:, :2], r["v"][1], rtol=0, atol=TOL)
        np.testing.assert_allclose(atoms.get_forces()[:, :2], r["f"][1], rtol=0, atol=TOL)
        np.testing.assert_array_equal(atoms.arrays["type"], r["types"][1] + 1)
        np.testing.assert_allclose(atoms.arrays["radius"], r["diam"][1] / 2, rtol=0, atol=TOL)
        np.testing.assert_array_equal(atoms.arrays["end"], r["ends"][1])
        assert atoms.info["Time"] == pytest.approx(r["time"][1], abs=TOL)
        # the box holds every grain
        lo = atoms.info["Origin"][:2]
        assert np.all(atoms.positions[:, :2] > lo) and np.all(atoms.positions[:, :2] < lo + atoms.cell.lengths()[:2])


def test_writing_a_trajectory_does_not_change_the_run(md):
    final, _, _ = md
    alone = _sim()
    protocols.drive(alone, STEPS)
    np.testing.assert_array_equal(alone.derivatives(), final)


def test_vtk_itself_reads_the_frames_and_the_network(md):
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    _, writers, rec = md
    w, r = writers["vtu"], rec.frames[-1]
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(w.paths[-1]))
    reader.Update()
    grid = reader.GetOutput()
    assert grid.GetNumberOfCells() == 15 and grid.GetCellType(0) == vtk.VTK_VERTEX
    np.testing.assert_allclose(vtk_to_numpy(grid.GetPoints().GetData())[:, :2], r["x"][1], rtol=0, atol=TOL)
    assert vtk_to_numpy(grid.GetFieldData().GetArray("time"))[0] == pytest.approx(r["time"][1], abs=TOL)
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(w.networks[-1]))
    reader.Update()
    net = reader.GetOutput()
    assert net.GetNumberOfCells() == len(read_vtk_xml(w.networks[-1])["CellData/kind"]) > 0
    assert net.GetCellType(0) == vtk.VTK_LINE


# ------------------------------------------------------------------ FIRE
def test_fire_frames_follow_the_iterations_and_hold_the_engine_state(fire):
    done, w, rec = fire
    iterations = int(done["iterations"][0])
    assert done["converged"][0] and iterations > 40
    assert len(w.paths) == len(rec.frames) == -(-iterations // 20)
    entries = read_pvd(w.directory / "grains.pvd")
    # FIRE has no physical time: the .pvd's clock is the iteration count (the last frame: the converged state)
    assert [t for t, _ in entries] == [20.0 * k for k in range(1, len(entries))] + [float(iterations)]
    for path, r in zip(w.paths, rec.frames, strict=True):
        m = meshio.read(path)
        np.testing.assert_allclose(m.points[:, :2], r["x"][0], rtol=0, atol=TOL)
        np.testing.assert_allclose(np.asarray(m.point_data["force"])[:, :2], r["f"][0], rtol=0, atol=TOL)
        assert int(np.ravel(m.field_data["step"])[0]) == int(r["steps"][0])
    first, last = (meshio.read(p).points for p in (w.paths[0], w.paths[-1]))
    assert np.abs(first - last).max() > 1e-6  # the minimiser moved the grains between frames


def test_writing_during_fire_does_not_change_the_minimisation(fire):
    done, _, _ = fire
    alone = _sim(strains=(0.01, 0.02))
    bare = taigran.Fire(alone, dt_start=1e-2, dt_max=0.03, force_tol=1e-6)
    protocols.drive(bare, 100_000)
    np.testing.assert_array_equal(bare.iterations, done["iterations"])
    np.testing.assert_array_equal(alone.positions(), done["positions"])


def test_a_new_stage_continues_the_series_clock(tmp_path):
    sim = _sim(strains=(0.01, 0.02))
    w = traj.TrajectoryWriter(tmp_path, "vtu", system=0)
    minimiser = taigran.Fire(sim, dt_start=1e-2, dt_max=0.03, force_tol=1e-6)
    protocols.drive(minimiser, 60, observers=[Attached(w, 30)], label="settle (FIRE)")
    minimiser.finish()
    protocols.drive(sim, 200, observers=[Attached(w, 100)], label="MD")
    times = [t for t, _ in read_pvd(tmp_path / "grains.pvd")]
    assert times == pytest.approx([30.0, 60.0, 60.1, 60.2], abs=TOL)


# ------------------------------------------------------------------ a killed run
def test_a_run_stopped_while_writing_leaves_the_earlier_frames_and_their_index(tmp_path, monkeypatch):
    sim = _sim()
    w = traj.TrajectoryWriter(tmp_path, "vtu", system=0)
    real = traj.write_network
    calls = []

    def dies_on_the_third(path, frame):
        calls.append(path)
        if len(calls) == 3:
            raise KeyboardInterrupt  # as a kill would: in the middle of the frame's files
        return real(path, frame)

    monkeypatch.setattr(traj, "write_network", dies_on_the_third)
    with pytest.raises(KeyboardInterrupt):
        protocols.drive(sim, STEPS, observers=[Attached(w, EVERY)])
    entries = read_pvd(tmp_path / "grains.pvd")
    assert [f for _, f in entries] == ["grains_00000.vtu", "grains_00001.vtu"]
    for _, f in entries:
        assert len(meshio.read(tmp_path / f).points) == 15
    assert [f for _, f in read_pvd(tmp_path / "network.pvd")] == ["network_00000.vtu", "network_00001.vtu"]


# ------------------------------------------------------------------ the command line
def _parse(argv):
    p = argparse.ArgumentParser()
    p.add_argument("--system", type=int, default=0)
    traj.add_trajectory_arguments(p)
    return p.parse_args(argv)


def test_no_traj_flag_no_observer():
    assert traj.trajectory_from_args(_parse([])) == []
    assert traj.trajectory_from_args(argparse.Namespace()) == []


@pytest.mark.parametrize(
    "argv, field, words",
    [
        (["--traj-every", "0"], "--traj-every", "a whole number of steps >= 1"),
        (["--traj-every", "-5"], "--traj-every", ">= 1"),
        (["--traj-format", "pdb"], "--traj-format", "vtu, lammps, xyz"),
        (["--traj-range", "0"], "--traj-range", "> 0"),
        (["--traj-range", "nan"], "--traj-range", "> 0"),
        (["--system", "2"], "--system", "0 to 1 (this run has 2)"),
        (["--system", "-1"], "--system", ">= 0"),
    ],
)
def test_bad_trajectory_flags_are_input_errors(argv, field, words, tmp_path):
    with pytest.raises(InputError) as err:
        traj.trajectory_from_args(_parse(["--traj", str(tmp_path / "t"), *argv]), systems=2)
    assert err.value.field == field and words in str(err.value)
    assert not (tmp_path / "t").exists()  # refused before the folder is made


def test_traj_all_without_traj_is_an_input_error():
    with pytest.raises(InputError) as err:
        traj.trajectory_from_args(_parse(["--traj-all"]))
    assert err.value.field == "--traj-all"


def test_folders_that_cannot_hold_a_trajectory_are_refused(tmp_path):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "grains_00000.vtu").write_text("")
    for directory, words in (
        (a_file, "this path is a file"),
        (a_file / "sub", "a folder taigran can create and write"),
        (earlier, "an earlier trajectory (grains_00000.vtu)"),
    ):
        with pytest.raises(InputError) as err:
            traj.trajectory_from_args(_parse(["--traj", str(directory)]))
        assert err.value.field == "--traj" and words in str(err.value)


def test_the_format_is_read_in_any_case_and_all_systems_by_flag(tmp_path):
    (a,) = traj.trajectory_from_args(_parse(["--traj", str(tmp_path), "--traj-format", " XYZ", "--traj-all"]))
    assert a.interval == traj.DEFAULT_TRAJ_EVERY and a.observer.fmt == "xyz" and a.observer.system is None


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--traj-every", "0"], "--traj-every"),
        (["--traj-format", "vtk"], "--traj-format"),
        (["--system", "9"], "0 to 1 (this run has 2)"),
        (["--traj-range", "-1"], "--traj-range"),
    ],
)
def test_cli_refuses_bad_trajectory_flags_with_exit_2_before_any_work(argv, words, tmp_path, monkeypatch, capsys):
    from taigran import scene

    monkeypatch.setattr(taigran, "run_scene", lambda *a, **k: pytest.fail("the simulation started"))
    code = scene.main(["strain", "--set", "protocol.strains=[0,0.01]", "--traj", str(tmp_path / "t"), *argv])
    err = capsys.readouterr().err
    assert code == 2 and words in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_refuses_an_unwritable_folder_with_exit_2(tmp_path, monkeypatch, capsys):
    from taigran import scene

    (tmp_path / "file").write_text("x")
    monkeypatch.setattr(taigran, "run_scene", lambda *a, **k: pytest.fail("the simulation started"))
    assert scene.main(["strain", "--traj", str(tmp_path / "file" / "traj")]) == 2
    err = capsys.readouterr().err
    assert "--traj" in err and "create and write" in err and "Traceback" not in err


def test_a_refused_run_leaves_no_trajectory_folder_behind(tmp_path, monkeypatch, capsys):
    from taigran import scene

    d = tmp_path / "new" / "traj"
    # refused by the frames' flags, checked after the trajectory's
    assert scene.main(["strain", "--traj", str(d), "--frames", str(tmp_path / "f"), "--size", "10x10"]) == 2
    assert not (tmp_path / "new").exists()

    def refuse(*a, **k):
        raise InputError("--out", "x", "a new or empty folder")

    monkeypatch.setattr(taigran, "run_scene", refuse)  # refused by the runner, after the flags
    assert scene.main(["strain", "--traj", str(d)]) == 2
    assert not (tmp_path / "new").exists() and "--out" in capsys.readouterr().err


def test_help_names_the_trajectory_flags():
    from taigran import scene

    text = scene.build_parser().format_help()
    for flag in ("--traj DIR", "--traj-every M", "--traj-format FMT", "--traj-all", "--traj-range X"):
        assert flag in text


@pytest.mark.parametrize("fmt", ["vtu", "xyz"])
def test_cli_strain_run_with_fire_settle_writes_a_trajectory(fmt, tmp_path, capsys):
    from taigran import scene

    out, d = tmp_path / "out", tmp_path / "traj"
    argv = ["strain", "--set", 'assembly.config="000 10 100 10 000 00"', "protocol.strains=[0,0.001]",
            "protocol.settle=fire", "--out", str(out), "--quiet", "--traj", str(d), "--traj-every", "50",
            "--traj-format", fmt, "--system", "1"]  # fmt: skip
    assert scene.main(argv) == 0, capsys.readouterr().err
    frames = sorted(d.glob(f"grains_*.{fmt}"))
    assert len(frames) >= 2 and (out / "results.json").exists()
    if fmt == "vtu":
        assert [f for _, f in read_pvd(d / "grains.pvd")] == [p.name for p in frames]
        assert len(sorted(d.glob("network_*.vtu"))) == len(frames)
    last = ase_io.read(frames[-1], format="extxyz") if fmt == "xyz" else meshio.read(frames[-1])
    assert len(last.positions if fmt == "xyz" else last.points) == 15


@pytest.mark.parametrize(
    "name, overrides, flags",
    [
        ("collide", [], ["--traj-format", "lammps", "--traj-all"]),  # MD, 8 systems in each frame
        ("block", ["assembly.columns=16", "assembly.rows=14"], ["--traj-every", "100"]),  # FIRE, the grains engine
    ],
)
def test_cli_collide_and_block_write_trajectories(name, overrides, flags, tmp_path, capsys):
    from taigran import scene

    d = tmp_path / "traj"
    argv = [name, *(["--set", *overrides] if overrides else []), "--out", str(tmp_path / "out"), "--quiet",
            "--traj", str(d), *flags]  # fmt: skip
    assert scene.main(argv) == 0, capsys.readouterr().err
    if name == "collide":
        last = ase_io.read(sorted(d.glob("grains_*.lammpstrj"))[-1], format="lammps-dump-text")
        assert len(last) == 2 * 8 and set(last.arrays["i_system"]) == set(range(8))
    else:
        entries = read_pvd(d / "grains.pvd")
        assert len(entries) >= 2 and all(b > a for (a, _), (b, _) in zip(entries, entries[1:], strict=False))
        m = meshio.read(d / entries[-1][1])
        net = read_vtk_xml(d / read_pvd(d / "network.pvd")[-1][1])
        assert len(m.points) == 216 and len(net["CellData/kind"]) > 216  # ~3 neighbours a grain


def test_the_cost_benchmark_runs():
    """benchmarks/trajectory_cost.py on the strip alone (the 10^5-grain block is a manual run): it cannot rot."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "TI_SKIP_VERSION_CHECK": "ON", "PYTHONPATH": str(root)}
    p = subprocess.run([sys.executable, str(root / "benchmarks" / "trajectory_cost.py"), "--sizes", "15",
                        "--repeats", "1"], capture_output=True, text=True, env=env, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr
    row = [ln for ln in p.stdout.splitlines() if ln.startswith("| 15 |")]
    assert len(row) == 1 and row[0].count("|") == 8, p.stdout

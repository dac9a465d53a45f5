"""The .vtu trajectory files (grains and force network) read by readers that know nothing of taigran.

meshio and the standard library's XML parser each read every file of a short run, and the numbers
they find are compared with the engine's own arrays at that frame. Both readers fail on the raw
appended data these files used to carry (not well-formed XML; meshio has no reader for the .vtp
PolyData the network was). VTK itself is tried where the ``vtk`` package is installed; that test
may skip, and the proof is the two above.
"""

from __future__ import annotations

import base64
import gc
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import taigran
from taigran import protocols
from taigran.observers import Attached
from taigran.observers import trajectory as traj

meshio = pytest.importorskip("meshio")

TOL = 1e-12
EVERY = 100
DTYPES = {"Float64": "<f8", "Int32": "<i4", "Int64": "<i8", "UInt8": "u1"}


class Engine:
    """The engine's own arrays at each frame (attached after the writer, at the same interval)."""

    def __init__(self):
        self.frames = []

    def __call__(self, sim, progress=None):
        if self.frames and self.frames[-1]["step"] == progress.step:
            return  # the driver's extra call when the last systems stop, at the same step
        pairs = [sim.pair_forces(b) for b in range(sim.B)]
        self.frames.append({"step": progress.step, "x": sim.positions(), "f": sim.forces(), "pairs": pairs})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Two 15-grain strips, 300 MD steps, a frame of the whole batch every 100 (every interacting pair
    in the network), and the engine's arrays at each frame."""
    scene = taigran.load_scene("strain", ['assembly.config="000 10 100 10 000 00"', "protocol.strains=[0.0,0.01]"])
    _, specs = protocols.strain_systems(scene)
    sim = taigran.Simulation(specs, dt=1e-3)
    w = traj.TrajectoryWriter(tmp_path_factory.mktemp("traj"), "vtu", system=None, near=float("inf"))
    engine = Engine()
    protocols.drive(sim, 300, observers=[Attached(w, EVERY), Attached(engine, EVERY)])
    del sim
    gc.collect()
    assert len(w.paths) == len(w.networks) == len(engine.frames) == 3
    return w, engine.frames


def xml_arrays(path: Path) -> tuple[ET.Element, dict]:
    """Every DataArray of a VTK XML file by the standard library's parser alone: the file's root and
    {section/name: array}, each checked against its own byte count."""
    root = ET.parse(path).getroot()  # raises on raw appended data: not well-formed XML
    assert (root.get("header_type"), root.get("byte_order")) == ("UInt64", "LittleEndian")
    out = {}
    for parent in root.iter():
        for arr in parent.findall("DataArray"):
            assert arr.get("format") == "binary"
            data = base64.b64decode(arr.text, validate=True)
            assert int(np.frombuffer(data[:8], "<u8")[0]) == len(data) - 8  # VTK's header: the byte count
            a = np.frombuffer(data[8:], DTYPES[arr.get("type")])
            comps = int(arr.get("NumberOfComponents"))
            out[f"{parent.tag}/{arr.get('Name')}"] = a.reshape(-1, comps) if comps > 1 else a
    return root, out


def _pairs(frame: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The batch's pairs as rows of the frame (system b's grains start at 15 b), their forces, systems."""
    ij = np.concatenate([p[0] + 15 * b for b, p in enumerate(frame["pairs"])])
    f = np.concatenate([p[1] for p in frame["pairs"]])
    system = np.repeat(np.arange(len(frame["pairs"])), [len(p[0]) for p in frame["pairs"]])
    return ij, f, system


def test_meshio_reads_the_force_network_as_the_engine_has_it(run):
    w, frames = run
    for path, frame in zip(w.networks, frames, strict=True):
        assert path.suffix == ".vtu"
        m = meshio.read(path)
        ij, f, system = _pairs(frame)
        assert [c.type for c in m.cells] == ["line"] and len(ij) > 30
        np.testing.assert_array_equal(m.cells[0].data, ij)
        np.testing.assert_allclose(m.points[:, :2], frame["x"].reshape(-1, 2), rtol=0, atol=TOL)
        cd = {k: np.asarray(v[0]).reshape(len(ij), -1) for k, v in m.cell_data.items()}
        cd = {k: v.ravel() if v.shape[1] == 1 else v for k, v in cd.items()}
        np.testing.assert_allclose(cd["force"][:, :2], f, rtol=0, atol=TOL)
        assert np.all(cd["force"][:, 2] == 0)
        x = m.points[:, :2]
        rij = x[ij[:, 0]] - x[ij[:, 1]]
        normal = np.einsum("pk,pk->p", f, rij) / np.linalg.norm(rij, axis=1)
        np.testing.assert_allclose(cd["normal_force"], normal, rtol=0, atol=TOL)
        np.testing.assert_array_equal(cd["i"], ij[:, 0] % 15)
        np.testing.assert_array_equal(cd["j"], ij[:, 1] % 15)
        np.testing.assert_array_equal(cd["system"], system)
        assert set(np.unique(cd["kind"])) == {traj.CONTACT, traj.BINDING}
        assert int(np.ravel(m.field_data["step"])[0]) == frame["step"]


def test_a_plain_xml_parser_reads_the_grains_and_the_network(run):
    w, frames = run
    for grains, network, frame in zip(w.paths, w.networks, frames, strict=True):
        root, g = xml_arrays(grains)
        piece = root.find("UnstructuredGrid/Piece").attrib
        assert (piece["NumberOfPoints"], piece["NumberOfCells"]) == ("30", "30")
        np.testing.assert_allclose(g["Points/points"][:, :2], frame["x"].reshape(-1, 2), rtol=0, atol=TOL)
        np.testing.assert_allclose(g["PointData/force"][:, :2], frame["f"].reshape(-1, 2), rtol=0, atol=TOL)
        np.testing.assert_array_equal(g["Cells/types"], traj.VTK_VERTEX)
        assert int(g["FieldData/step"][0]) == frame["step"]
        root, n = xml_arrays(network)
        ij, f, _ = _pairs(frame)
        assert root.find("UnstructuredGrid/Piece").get("NumberOfCells") == str(len(ij))
        np.testing.assert_array_equal(n["Cells/connectivity"].reshape(-1, 2), ij)
        np.testing.assert_array_equal(n["Cells/offsets"], np.arange(2, 2 * len(ij) + 1, 2))
        np.testing.assert_array_equal(n["Cells/types"], traj.VTK_LINE)
        np.testing.assert_allclose(n["CellData/force"][:, :2], f, rtol=0, atol=TOL)
        np.testing.assert_allclose(n["Points/points"], g["Points/points"], rtol=0, atol=0)


def test_inline_base64_costs_a_third_more_than_the_raw_bytes(run):
    """base64 is 4/3 of the bytes it encodes; the XML around the arrays adds little."""
    w, _ = run
    for path in (w.paths[-1], w.networks[-1]):
        _, arrays = xml_arrays(path)
        raw = sum(a.nbytes + 8 for a in arrays.values())  # the bytes and their headers, as raw appended data holds
        assert 4 / 3 * raw < path.stat().st_size < 4 / 3 * raw + 150 * len(arrays) + 300, path.name


def test_a_network_with_no_pair_is_still_a_valid_file(tmp_path):
    """No pair in range: zero line cells. VTK and the XML parser read it; meshio 5.3 reads no grid with
    zero cells (an IndexError in its cell reader, whatever the layout), so it is not asked to here."""
    M = 3
    frame = traj.Frame(
        step=7, time=0.007, unit="step", positions=np.arange(6.0).reshape(M, 2), velocities=np.zeros((M, 2)),
        forces=np.zeros((M, 2)), diameters=np.ones(M), types=np.zeros(M, np.int32), ends=np.zeros(M, np.int32),
        system=np.zeros(M, np.int32), grain=np.arange(M, dtype=np.int32), i=np.zeros(0, np.int64),
        j=np.zeros(0, np.int64), normal=np.zeros(0), pair_force=np.zeros((0, 2)), kind=np.zeros(0, np.int32),
    )  # fmt: skip
    path = traj.write_network(tmp_path / "network_00000.vtu", frame)
    root, n = xml_arrays(path)
    assert root.find("UnstructuredGrid/Piece").get("NumberOfCells") == "0"
    assert len(n["Cells/connectivity"]) == len(n["CellData/normal_force"]) == 0
    np.testing.assert_array_equal(n["Points/points"][:, :2], frame.positions)


def test_vtk_reads_the_grains_and_the_network(run):
    """VTK's own reader (skipped without the vtk package; the tests above are the proof)."""
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    w, frames = run
    for path, cell_type in ((w.paths[-1], vtk.VTK_VERTEX), (w.networks[-1], vtk.VTK_LINE)):
        reader = vtk.vtkXMLUnstructuredGridReader()
        reader.SetFileName(str(path))
        reader.Update()
        grid = reader.GetOutput()
        assert grid.GetNumberOfCells() > 0 and grid.GetCellType(0) == cell_type
        np.testing.assert_allclose(vtk_to_numpy(grid.GetPoints().GetData())[:, :2], frames[-1]["x"].reshape(-1, 2),
                                   rtol=0, atol=TOL)  # fmt: skip
    ij, f, _ = _pairs(frames[-1])
    np.testing.assert_allclose(vtk_to_numpy(grid.GetCellData().GetArray("force"))[:, :2], f, rtol=0, atol=TOL)
    np.testing.assert_array_equal(vtk_to_numpy(grid.GetCells().GetConnectivityArray()).reshape(-1, 2), ij)

"""The paper's initial configuration (Eqs. 17-20), its generalisation, bitstrings and C."""

import math

import numpy as np
import pytest

from taigran.errors import InputError
from taigran.lattice import (
    Lattice,
    concentration,
    enumerate_configs,
    format_config,
    paper_positions,
    parse_config,
)
from taigran.model import A, E, I


def test_paper_coordinates_for_n15():
    x = paper_positions(15)
    c = math.cos(math.pi / 6)
    expected = [
        (0, 1), (0, 0), (0, -1),
        (c, 0.5), (c, -0.5),
        (2 * c, 1), (2 * c, 0), (2 * c, -1),
        (3 * c, 0.5), (3 * c, -0.5),
        (4 * c, 1), (4 * c, 0), (4 * c, -1),
        (5 * c, 0.5), (5 * c, -0.5),
    ]  # fmt: skip
    np.testing.assert_allclose(x, expected, atol=1e-15)


def test_generalised_lattice_reproduces_the_paper():
    lat = Lattice(columns=6, height=3)
    assert lat.n == 15
    np.testing.assert_allclose(lat.positions, paper_positions(15), atol=1e-15)
    assert lat.L0 == pytest.approx(4.330127018922193, abs=1e-12)
    assert lat.column_sizes == (3, 2, 3, 2, 3, 2)
    assert np.flatnonzero(lat.left).tolist() == [0, 1, 2]
    assert np.flatnonzero(lat.right).tolist() == [13, 14]


def test_generalised_lattice_is_a_touching_hexagonal_packing():
    lat = Lattice(columns=9, height=5, diameter=2.0)
    x = lat.positions
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    d[np.diag_indices_from(d)] = np.inf
    assert d.min() == pytest.approx(2.0, rel=1e-12)  # nearest neighbours touch, none overlap
    assert lat.n == 5 * 5 + 4 * 4
    assert lat.L0 == pytest.approx(8 * 2.0 * math.cos(math.pi / 6))


def test_bitstring_round_trip_and_types():
    lat = Lattice()
    types = parse_config("000 10 100 10 000 00", lat)
    assert types.tolist() == [E, E, E, I, A, I, A, A, I, A, A, A, A, E, E]
    assert format_config(types, lat) == "000 10 100 10 000 00"
    assert np.array_equal(parse_config("000101001000000", lat), types)  # spaces optional


def test_concentration_counts_end_grains_as_adhesive():
    lat = Lattice()
    assert concentration(parse_config("000 10 100 10 000 00", lat)) == pytest.approx(3 / 15)
    assert concentration(parse_config("000 10 011 10 000 00", lat)) == pytest.approx(4 / 15)
    assert concentration(parse_config("000 00 000 00 000 00", lat)) == 0.0


@pytest.mark.parametrize(
    "text, words",
    [
        ("000 10 100 10 000", "15 bits"),
        ("000 10 1x0 10 000 00", "only the characters"),
        ("100 10 100 10 000 00", "end column"),
        ("000 10 100 10 000 01", "end column"),
        ("0001 0 100 10 000 00", "groups"),
    ],
)
def test_bad_bitstrings_say_what_is_wrong(text, words):
    with pytest.raises(InputError) as err:
        parse_config(text, Lattice())
    assert words in str(err.value) and "assembly.config" in str(err.value)


def test_enumeration_of_placements():
    lat = Lattice()
    configs = enumerate_configs(lat, 3)
    assert len(configs) == math.comb(10, 3) == 120
    assert len(set(configs)) == 120
    assert all(concentration(parse_config(c, lat)) == pytest.approx(0.2) for c in configs)
    assert sum(len(enumerate_configs(lat, k)) for k in range(11)) == 1024


def test_lattice_rejects_degenerate_sizes():
    with pytest.raises(InputError, match="assembly.columns"):
        Lattice(columns=1)
    with pytest.raises(InputError, match="assembly.rows"):
        Lattice(height=1)

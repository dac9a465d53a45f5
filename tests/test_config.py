"""Scenes as data: loading, overrides and the messages for bad input."""

import subprocess
import sys

import pytest

import taigran
from taigran.config import load_scene, parse_override
from taigran.errors import InputError


def test_scenes_load_with_their_defaults():
    s = load_scene("strain")
    assert s.protocol.kind == "strain" and s.model.k_r == 50.0
    # MD settling at omega dt = 0.1; the paper mode at the paper's step
    assert s.integrator.dt == 1e-2 and s.protocol.paper_dt == 1e-3 and s.integrator.dt_check == "refuse"
    assert 0.0 in s.protocol.strains
    c = load_scene("collide")
    assert c.protocol.kind == "collide" and c.model.k1 == 0.0
    assert c.integrator.dt == 1e-3 and c.integrator.events is False


def test_overrides_take_toml_values_and_bare_words():
    assert parse_override("integrator.dt=1e-4") == ("integrator.dt", 1e-4)
    assert parse_override("integrator.scheme=verlet") == ("integrator.scheme", "verlet")
    assert parse_override("protocol.strains=[0,0.0025]") == ("protocol.strains", [0, 0.0025])
    assert parse_override('assembly.config="000 10 100 10 000 00"')[1] == "000 10 100 10 000 00"
    s = load_scene("strain", ["model.k_r=100", "protocol.strains=[0, 1e-4]", "integrator.scheme=verlet"])
    assert s.model.k_r == 100.0 and s.protocol.strains == [0.0, 1e-4] and s.integrator.scheme == "verlet"


@pytest.mark.parametrize(
    "override, words",
    [
        ("integrator.dtt=1e-4", "did you mean 'dt'"),
        ("modle.k_r=1", "did you mean 'model'"),
        ("integrator.dt=-1", "integrator.dt"),
        ("integrator.dt=fast", "a number"),
        ("model.k_r=-5", "model.k_r"),
        ("protocol.strains=[]", "non-empty"),
        ("protocol.strains=[-1.5]", "> -1"),
        ("protocol.settle=forever", "'md', 'fire', 'paper'"),
        ("integrator.scheme=rk4", "gear5"),
        ("model.b=[1,0,1]", "positive integers"),
    ],
)
def test_bad_values_name_the_field_and_what_is_valid(override, words):
    with pytest.raises(InputError) as err:
        load_scene("strain", [override])
    assert words in str(err.value)
    assert "strain.toml" in str(err.value)


def test_unknown_scene_suggests_the_nearest():
    with pytest.raises(InputError, match="did you mean 'strain'"):
        load_scene("strian")


def test_malformed_toml_is_reported(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[model\nk_r = 1")
    with pytest.raises(InputError, match="valid TOML"):
        load_scene(str(bad))


def test_cli_bad_input_exits_2_without_traceback(tmp_path):
    out = tmp_path / "o"
    p = subprocess.run(
        [sys.executable, "-m", "taigran.scene", "strain", "--out", str(out), "--set", "integrator.dt=-1"],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2
    assert "integrator.dt" in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()


def test_cli_help_lists_scenes_and_options():
    p = subprocess.run([sys.executable, "-m", "taigran.scene", "--help"], capture_output=True, text=True)
    assert p.returncode == 0
    for word in ("strain", "collide", "--set", "--out"):
        assert word in p.stdout


def test_public_api_is_what_the_cli_uses():
    for name in ("run_scene", "load_scene", "Simulation", "fit_modulus", "Lattice"):
        assert hasattr(taigran, name)

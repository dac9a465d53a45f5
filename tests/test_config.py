"""Scenes as data: loading, overrides and the messages for bad input."""

import subprocess
import sys

import pytest

import taigran
from taigran.config import apply_overrides, load_scene, parse_override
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


def test_a_table_override_merges_into_the_section():
    block = load_scene("block")
    s = load_scene("block", ["model={k_r=60}"])
    assert s.model.k_r == 60.0
    # the scene's other model keys stay (block's cutoff keeps the grains layout and its physics)
    assert s.model.cutoff == block.model.cutoff == 2.5
    assert (s.model.k1, s.model.k2, s.model.k_v) == (block.model.k1, block.model.k2, block.model.k_v)
    p = load_scene("block", ["protocol={force_tol=1e-6}"])
    assert p.protocol.force_tol == 1e-6 and p.protocol.settle == "fire" and p.protocol.strains == block.protocol.strains


def test_nested_tables_merge_recursively_and_values_replace():
    data = {"a": {"b": {"c": 1, "d": 2}, "e": [1, 2]}}
    out = apply_overrides(data, ["a={b={c=5}, e=[3]}"])
    assert out == {"a": {"b": {"c": 5, "d": 2}, "e": [3]}}
    assert data == {"a": {"b": {"c": 1, "d": 2}, "e": [1, 2]}}  # the input is not changed
    assert apply_overrides({"a": {"b": 1}}, {"a": 5}) == {"a": 5}  # a value replaces a table


@pytest.mark.parametrize(
    "text, words",
    [
        ("", "this file is empty"),
        ("# only a comment\n", "this file is empty"),
        ("k_r = 50\ndt = 1e-3\n", "field of [model]"),
        ("[model]\nk_r = 50\n", "a [protocol] section"),
        ("[protocol]\nstrains = [0, 1e-4]\n", "protocol.kind"),
    ],
)
def test_a_scene_without_a_protocol_kind_is_refused(tmp_path, text, words):
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(InputError) as err:
        load_scene(str(f))
    assert words in str(err.value) and "s.toml" in str(err.value)
    assert "strain" in str(err.value) or "[model]" in str(err.value)  # names what would be valid


def test_a_minimal_scene_is_a_protocol_kind(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[protocol]\nkind = "strain"\n')
    s = load_scene(str(f))
    assert s.protocol.kind == "strain" and s.scene.name == "s" and s.model.k_r == 50.0


@pytest.mark.parametrize(
    "override",
    ["model.diameter=1e200", "model.diameter=1e-200", "model.mass=1e-300", "model.k_r=1e300",
     "model.k1=1e300", "model.cutoff=1e300", "model.b=[1,1,1000000000000]"],
)  # fmt: skip
def test_model_numbers_outside_their_range_are_refused(override):
    with pytest.raises(InputError) as err:
        load_scene("strain", [override])
    assert override.split("=")[0] in str(err.value)


def test_model_numbers_inside_the_range_keep_derived_quantities_finite():
    import math

    from taigran.model import MAGNITUDE, Model, contact_time

    for D in MAGNITUDE:
        for m in MAGNITUDE:
            for k in MAGNITUDE:
                model = Model(k1=MAGNITUDE[1], k_r=k, k_v=0.0, mass=m, diameter=D, b=(10**6,) * 3)
                kbb = model.k_table() * 1e12
                for value in (D**2 * 2.5, kbb.max() / D**2, k * D**2, math.sqrt(2 * k / m), contact_time(model)):
                    assert math.isfinite(value) and value > 0


def test_events_on_a_large_system_are_refused_at_load():
    with pytest.raises(InputError, match="integrator.events.*grains layout"):
        load_scene("block", ["integrator.scheme=verlet", "integrator.events=true"])
    with pytest.raises(InputError, match="integrator.events.*registers"):  # 10x10 = 95 grains, no cutoff
        load_scene("strain", ["integrator.scheme=verlet", "integrator.events=true", "assembly.columns=10",
                              "assembly.rows=10", 'assembly.config=""'])  # fmt: skip
    assert load_scene("collide", ["integrator.scheme=verlet", "integrator.events=true"]).integrator.events


def test_batch_shapes_are_counted_from_the_scene():
    assert load_scene("strain").protocol.batch_shape(load_scene("strain")) == (4, 15)
    s = load_scene("block")
    assert s.protocol.batch_shape(s) == (3, 1020)
    c = load_scene("collide", ["protocol.phases=5"])
    assert c.protocol.batch_shape(c) == (5, 2)
    t = load_scene("table1")
    assert t.protocol.batch_shape(t) == (6 * 3, 15)


def test_the_shipped_scenes_are_found_in_the_checkout():
    files = taigran.config.scene_files()
    assert set(files) >= {"strain", "collide", "block"}
    assert taigran.scene_names() == sorted(files)
    desc = taigran.config.scene_descriptions()
    assert all(desc[n] for n in files), desc

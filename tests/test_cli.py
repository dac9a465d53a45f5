"""The command line as a user meets it: argument order, early refusals, warnings, --list, the wheel.

Every run here is refused or answered before any simulation, so each takes about a second (the
import); the full install-and-run of the wheel is in .ci/run.
"""

import os
import re
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

import taigran
from taigran import config
from taigran.backend import available_cores as cpu_count

ROOT = Path(__file__).resolve().parent.parent


def cli(*args, cwd=None, timeout=60):
    env = {**os.environ, "TI_SKIP_VERSION_CHECK": "ON", "TAIGRAN_CACHE_DIR": str(ROOT / ".ticache")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    start = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-m", "taigran.scene", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=timeout,
    )
    return p.returncode, p.stdout, p.stderr, time.perf_counter() - start


def refused(*args, words=(), tmp_path=None):
    """Exit 2, one line naming ``words``, no traceback, and (with tmp_path) no output folder."""
    extra = ["--out", str(tmp_path / "out")] if tmp_path else []
    code, out, err, wall = cli(*args, *extra)
    shown = f"args={args}\nstdout={out}\nstderr={err}"
    assert code == 2, shown
    assert "Traceback" not in err and "internal error" not in err, shown
    for w in words:
        assert w in err, shown
    if tmp_path:
        assert not (tmp_path / "out").exists(), shown
    return err, wall


@pytest.mark.parametrize("order", ["name first", "name last", "name between"])
def test_name_before_or_after_set(order, tmp_path):
    sets = ["--set", "protocol.strains=[0,1e-4]", "integrator.dt=1e-2"]
    frames = ["--frames", str(tmp_path / "f"), "--system", "2"]
    args = {
        "name first": ["strain", *sets, *frames],
        "name last": [*frames, *sets, "strain"],
        "name between": ["--set", "protocol.strains=[0,1e-4]", "strain", "--set", "integrator.dt=1e-2", *frames],
    }[order]
    # the batch of two strains shows that NAME and both overrides were read
    refused(*args, words=["--system", "this run has 2"], tmp_path=tmp_path)


def test_a_word_that_is_not_key_value_is_still_an_override_error(tmp_path):
    refused("strain", "--set", "integrator.dt=1e-4", "fast", words=["--set", "key=value"], tmp_path=tmp_path)


def test_a_table_override_keeps_the_scenes_other_keys(tmp_path):
    # block's cutoff survives model={k_r=60}: the events refusal names it (it would be absent otherwise)
    err, _ = refused(
        "--set", "model={k_r=60}", "integrator.scheme=verlet", "integrator.events=true", "block",
        words=["integrator.events", "model.cutoff = 2.5"], tmp_path=tmp_path,
    )  # fmt: skip


def test_events_on_a_large_block_are_refused_before_work(tmp_path):
    err, wall = refused(
        "block", "--set", "integrator.scheme=verlet", "integrator.events=true",
        words=["integrator.events", "grains layout"], tmp_path=tmp_path,
    )  # fmt: skip
    assert wall < 20


def test_a_huge_diameter_is_refused_with_a_message(tmp_path):
    err, wall = refused("strain", "--set", "model.diameter=1e200", words=["model.diameter", "1e+09"], tmp_path=tmp_path)
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("scene, batch", [("strain", 4), ("block", 3), ("collide", 8)])
def test_system_past_the_batch_is_refused_before_work(scene, batch, tmp_path):
    err, wall = refused(
        scene, "--frames", str(tmp_path / "f"), "--system", str(batch),
        words=["--system", f"0 to {batch - 1}", f"this run has {batch}"], tmp_path=tmp_path,
    )  # fmt: skip
    assert not (tmp_path / "f").exists()
    assert wall < 20  # the block alone runs for minutes


def test_more_threads_than_cores_warns_in_one_line(tmp_path):
    n = cpu_count() + 1
    err, _ = refused("strain", "--threads", str(n), "--frames", str(tmp_path / "f"), "--system", "99",
                     tmp_path=tmp_path)  # fmt: skip
    warning = [line for line in err.splitlines() if line.startswith("taigran: warning:")]
    assert len(warning) == 1 and f"{n} threads" in warning[0] and f"{cpu_count()} core" in warning[0], err
    err, _ = refused("strain", "--threads", str(cpu_count()), "--system", "99", "--frames", str(tmp_path / "f"),
                     tmp_path=tmp_path)  # fmt: skip
    assert "warning" not in err


def test_list_shows_every_scene_with_its_description():
    code, out, err, _ = cli("--list")
    assert code == 0, err
    desc = config.scene_descriptions()
    assert len(desc) >= 7
    lines = out.splitlines()
    assert len(lines) == len(desc)
    for name, text in desc.items():
        assert text
        assert any(re.match(rf"{re.escape(name)}\s+{re.escape(text)}$", line) for line in lines), (name, out)


def test_help_still_lists_the_scenes_and_the_order_rule():
    code, out, _, _ = cli("--help")
    assert code == 0
    assert "strain" in out and "merges" in out and "before or" in out


# ------------------------------------------------------------------ the wheel
@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built from a copy of the sources (a stale build/ cannot leak in)."""
    import shutil

    work = tmp_path_factory.mktemp("wheel")
    src = work / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "taigran", src / "taigran", ignore=ignore)
    for data in ("scenes", "sweeps"):  # the package-data folders pyproject.toml maps into taigran
        shutil.copytree(ROOT / data, src / data, ignore=ignore)
    cmd = [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(work / "dist"), str(src)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if p.returncode != 0:
        text = p.stdout + p.stderr
        offline = ("No matching distribution", "Could not find a version", "NewConnectionError", "Network")
        if any(w in text for w in offline):  # pip cannot fetch setuptools for the isolated build
            pytest.skip("cannot build the wheel here (no package index for setuptools): " + text[-300:])
        raise AssertionError(text)
    (whl,) = (work / "dist").glob("taigran-*.whl")
    return whl


def test_the_wheel_carries_every_scene_and_every_package(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for data in ("scenes", "sweeps"):
        for f in sorted((ROOT / data).glob("*.toml")):
            assert f"taigran/{data}/{f.name}" in names, f"{f.name} is not in {wheel.name}"
    for init in sorted((ROOT / "taigran").rglob("__init__.py")):
        rel = init.relative_to(ROOT).as_posix()
        assert rel in names, f"{rel}: a package missing from pyproject.toml's [tool.setuptools] packages"
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "taigran").rglob("*.py")}
    assert modules <= names, modules - names


def test_an_installed_layout_finds_the_scenes_as_package_data(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = f"""
import sys
sys.path.insert(0, {str(site)!r})
from pathlib import Path
import taigran
from taigran import config
site = Path({str(site)!r}).resolve()
assert site in Path(taigran.__file__).resolve().parents, taigran.__file__
files = config.scene_files()
assert sorted(files) == {sorted(p.stem for p in (ROOT / "scenes").glob("*.toml"))!r}, files
assert all(site in Path(str(f)).resolve().parents for f in files.values()), files
s = config.load_scene("strain")
assert s.protocol.kind == "strain" and s.scene.name == "strain"
print("ok", config.scene_dir())
"""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(TI_SKIP_VERSION_CHECK="ON", TAIGRAN_CACHE_DIR=str(ROOT / ".ticache"))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "ok" in p.stdout and str(site) in p.stdout


def test_the_public_api_names_the_scene_lookup():
    assert taigran.scene_names() == list(config.scene_files())

"""The one place that initialises Taichi.

CPU and float64 by default. ``ti.gpu`` and ``ti.opengl`` crash the process on a
machine without a GPU, so they are never selected; ``cuda`` and ``vulkan`` are
tried only when asked for, and fall back to the CPU with a one-line message.
``auto`` picks CUDA where a working CUDA device is present, else the CPU: without any
sign of an NVIDIA device (no ``/dev/nvidia*`` node, no CUDA driver library) it is the
CPU at once; with one, Taichi is first started on CUDA in a child process (a crash
there cannot take this one down) and CUDA is used only if that succeeded.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from . import interrupts

# The command line's Ctrl-C counts from its first instant: this module is the package's first import,
# and importing Taichi and NumPy takes about half a second (nothing is done for a library import).
interrupts.hold_early_if_cli()

# Must be set before taichi is imported: no network check, no banner on stdout.
os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "false")
os.environ.setdefault("TI_LOG_LEVEL", "warn")

import taichi as ti  # noqa: E402

from . import taichi_patches  # noqa: E402

taichi_patches.apply()  # the front end's memos: every kernel compiles to the same code, sooner
from .errors import InputError  # noqa: E402
from .io import make_writable_dir  # noqa: E402
from .io import versions as _io_versions  # noqa: E402

ARCHES = ("cpu", "cuda", "vulkan", "auto")
PROBE_SECONDS = 120  # the child that starts Taichi on CUDA; a first start can compile for a while
PRECISIONS = ("f64", "f32")


@dataclass(frozen=True)
class BackendConfig:
    arch: str = "cpu"
    precision: str = "f64"
    threads: int | None = None
    cache_dir: str | None = None
    debug: bool = False


_active: BackendConfig | None = None
_actual_arch: str | None = None
_epoch = 0  # counts Taichi initialisations: fields made in an earlier one are invalid


def default_cache_dir() -> Path:
    """Taichi's offline kernel cache: ``$TAIGRAN_CACHE_DIR`` or the user cache folder."""
    env = os.environ.get("TAIGRAN_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "taigran" / "ticache"


def prepare_cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """The kernel cache folder, made and probed for writing; an InputError (exit 2) naming where it
    came from (``cache_dir``, ``$TAIGRAN_CACHE_DIR``, ``$XDG_CACHE_HOME`` or the home folder) if it
    cannot be used, rather than a failure inside Taichi (an "internal error")."""
    if cache_dir:
        where, cache = "cache_dir", Path(cache_dir)
    else:
        cache = default_cache_dir()
        if os.environ.get("TAIGRAN_CACHE_DIR"):
            where = "TAIGRAN_CACHE_DIR"
        elif os.environ.get("XDG_CACHE_HOME"):
            where = "XDG_CACHE_HOME (the kernel cache goes to $XDG_CACHE_HOME/taigran/ticache; set TAIGRAN_CACHE_DIR)"
        else:
            where = "the kernel cache folder (set TAIGRAN_CACHE_DIR to another)"
    try:
        make_writable_dir(cache)
    except OSError as exc:
        why = f"{exc.strerror}: {exc.filename}" if exc.strerror and exc.filename else exc.strerror or str(exc)
        raise InputError(
            where, str(cache), f"a folder taigran can create and write for its kernel cache ({why})"
        ) from None
    return cache


def init(
    arch: str = "cpu",
    precision: str = "f64",
    threads: int | None = None,
    cache_dir: str | os.PathLike | None = None,
    debug: bool = False,
) -> BackendConfig:
    """Initialise Taichi once; a second call with the same settings does nothing.

    A call with different settings resets Taichi, which invalidates every field
    made before it: build simulations after choosing the backend.
    """
    global _active, _actual_arch
    if arch not in ARCHES:
        raise InputError("backend.arch", arch, f"one of {', '.join(ARCHES)}")
    if precision not in PRECISIONS:
        raise InputError("backend.precision", precision, "'f64' (default) or 'f32'")
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise InputError("backend.threads", threads, "a positive integer")
    config = BackendConfig(arch, precision, threads, str(cache_dir) if cache_dir else None, debug)
    if _active == config:
        return config
    cache = prepare_cache_dir(cache_dir)  # before the reset: a refused folder leaves Taichi as it was
    if _active is not None:
        ti.reset()
    kwargs = dict(
        default_fp=ti.f64 if precision == "f64" else ti.f32,
        default_ip=ti.i32,
        offline_cache=True,
        offline_cache_file_path=str(cache),
        debug=debug,
        # IEEE arithmetic as written: results match the NumPy oracle to round-off and do
        # not depend on how LLVM reassociates; measured no slower on the 15-grain strip.
        fast_math=False,
    )
    # Taichi's own default counts every core of the machine, also those this process may not run on
    # (taskset, a cgroup, a batch slot): default to the cores it may use.
    kwargs["cpu_max_num_threads"] = threads if threads is not None else available_cores()
    actual = arch = resolve_auto() if arch == "auto" else arch
    if arch == "cpu":
        _quiet_init(ti.cpu, kwargs)
    else:
        try:
            _quiet_init(getattr(ti, arch), kwargs)
            actual = _arch_name(ti.lang.impl.current_cfg().arch)
        except Exception:  # noqa: BLE001 - any failure to start the device means: use the CPU
            actual = "cpu"
        if actual != arch:
            print(f"taigran: arch '{arch}' is not available here; running on the CPU", file=sys.stderr)
            ti.reset()
            _quiet_init(ti.cpu, kwargs)
            actual = "cpu"
    global _epoch
    _epoch += 1
    _active = config
    _actual_arch = actual
    return config


_auto: str | None = None  # what "auto" resolved to in this process


def cuda_evidence() -> str | None:
    """A sign that this machine has an NVIDIA device (its device node or the CUDA driver library),
    or None. No sign means no CUDA device: "auto" then needs no probe."""
    nodes = sorted(str(p) for p in Path("/dev").glob("nvidia[0-9]*")) if Path("/dev").is_dir() else []
    if nodes:
        return nodes[0]
    import ctypes.util

    return ctypes.util.find_library("cuda")  # e.g. "libcuda.so.1"


PROBE_CODE = (
    "import contextlib, io, os\n"
    "os.environ.setdefault('TI_SKIP_VERSION_CHECK', 'ON')\n"
    "import taichi as ti\n"
    "with contextlib.redirect_stdout(io.StringIO()):\n"
    "    ti.init(arch=ti.cuda)\n"
    "print('arch=' + str(ti.lang.impl.current_cfg().arch).split('.')[-1])\n"
)


def probe_cuda(timeout: float = PROBE_SECONDS) -> tuple[bool, str]:
    """Start Taichi on CUDA in a child process: (whether it ran on CUDA, why not)."""
    import subprocess

    try:
        p = subprocess.run([sys.executable, "-c", PROBE_CODE], capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.SubprocessError) as exc:
        return False, f"the CUDA probe could not run ({exc.__class__.__name__})"
    if p.returncode == 0 and "arch=cuda" in p.stdout:
        return True, ""
    if p.returncode < 0:
        return False, f"the CUDA probe crashed (signal {-p.returncode})"
    return False, "Taichi did not start on CUDA" + (f" (exit {p.returncode})" if p.returncode else "")


def resolve_auto() -> str:
    """ "cuda" where a CUDA device works, else "cpu" (with a line on stderr where a device was seen
    but did not work). Probed once per process."""
    global _auto
    if _auto is None:
        seen = cuda_evidence()
        if seen is None:
            _auto = "cpu"
        else:
            ok, why = probe_cuda()
            _auto = "cuda" if ok else "cpu"
            if not ok:
                print(f"taigran: arch 'auto': {seen} is present but {why}; running on the CPU", file=sys.stderr)
    return _auto


def epoch() -> int:
    """Which Taichi initialisation is current (fields from another one must not be used)."""
    ensure()
    return _epoch


@contextlib.contextmanager
def without_cfg_pass(skip: bool = True):
    """Kernels first compiled inside this block skip Taichi's CFG pass (``cfg_optimization``); with
    ``skip`` False the block changes nothing (a call site that skips it for some kernels only).

    Taichi reads the setting when a kernel compiles (its first call with new template arguments), so a
    call site can turn it off for one kernel. Off, the store-to-load forwarding it does over every local
    and array element (quadratic in them) is left to LLVM, which makes the same code. Measured, the same
    bits and run time, cold compiles 2.5-9x shorter: the register loop and the pairs kernel (2.2 -> 0.7 s,
    4.0 -> 0.9 s for Gear-5, 2026-12-17), the lanes kernel (28 -> 3 s), the grains layout's frictional step
    and checks (9.9 -> 4.0 s; benchmarks/RESULTS.md, section 17). The frictionless grains layout ran 1-20 %
    slower without it in some measurements, level in others (RESULTS 17), and Taichi's LLVM codegen fails
    an assertion on the frictional ``pair_forces`` kernel without it, so the pass stays on everywhere else.
    """
    if not skip:
        yield
        return
    cfg = ti.lang.impl.current_cfg()
    was = cfg.cfg_optimization
    cfg.cfg_optimization = False
    try:
        yield
    finally:
        cfg.cfg_optimization = was


def _quiet_init(arch, kwargs: dict) -> None:
    # ti.init prints "[Taichi] Starting on arch=..." to stdout, which would pollute piped output.
    with contextlib.redirect_stdout(io.StringIO()):
        ti.init(arch=arch, **kwargs)


def _arch_name(arch) -> str:
    name = str(arch).split(".")[-1]
    return "cpu" if name in ("x64", "arm64") else name


def shutdown() -> None:
    """Release Taichi now rather than at interpreter exit.

    Measured here: a process that made many simulations and ti.GUI canvases
    could segfault in the garbage collection that follows Taichi's own exit
    handler; an explicit reset before exit does not.
    """
    global _active, _actual_arch
    if _active is not None:
        ti.reset()
        _active = None
        _actual_arch = None


def ensure() -> BackendConfig:
    """Initialise with the defaults unless something already did."""
    return _active if _active is not None else init()


def active() -> BackendConfig | None:
    return _active


def actual_arch() -> str:
    """The arch kernels really run on (after any fallback)."""
    ensure()
    return _actual_arch or "cpu"


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity), else the machine's."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def cpu_threads() -> int:
    """Threads the CPU backend runs parallel loops on."""
    cfg = ensure()
    return cfg.threads or available_cores()


# Taichi's CPU backend hands each thread a chunk of at least this many iterations of a kernel's outer loop (its
# make_cpu_multithreaded_range_for pass; ``ti.loop_config(block_dim=...)`` does not change it): a loop over
# fewer tasks than this times the threads runs on fewer threads, a loop of 2 tasks on one.
CPU_MIN_CHUNK = 512


def spread(n_tasks: int) -> int:
    """The stride that gives every CPU thread its share of ``n_tasks`` tasks of a kernel's outer loop: the loop
    runs ``n_tasks * spread(n_tasks)`` iterations and works on those where ``t % spread == 0`` (task
    ``t // spread``). 1 on one thread: the whole loop is its chunk anyway."""
    threads = cpu_threads()
    return 1 if threads == 1 else max(1, -(-CPU_MIN_CHUNK * threads // max(n_tasks, 1)))


def real():
    """The Taichi float type of the active precision."""
    cfg = ensure()
    return ti.f64 if cfg.precision == "f64" else ti.f32


def versions() -> dict:
    """The versions every result records; read from the installed metadata (``taigran.io.versions``)."""
    return _io_versions()

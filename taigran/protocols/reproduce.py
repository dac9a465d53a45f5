"""The paper's tables and figures: many configurations (and k1/k2 ratios), in its fixed-time mode and settled."""

from __future__ import annotations

import copy
import dataclasses
import math
import time
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import analysis, interrupts, io
from ..config import Scene
from ..errors import InputError
from ..lattice import Lattice, concentration, enumerate_configs, format_config, parse_config
from ..model import A, I
from ..observers import Attached
from ..validators import choice
from .base import ProtocolSpec
from .settle import (
    Variant,
    binding_tension,
    fit_variants,
    paper_intervals,
    settle_and_measure,
    settle_stages,
    strain_systems,
    system_lengths,
    unsettled_notes,
)
from .strain import StrainProtocol, check_configs, kink_notes


@dataclass
class ReproduceProtocol(StrainProtocol):
    """The paper's tables and figures: many configurations (and k1/k2 ratios), two settle modes."""

    kind: str = "reproduce"
    FRICTION: typing.ClassVar[bool] = False  # the paper's tables: its frictionless model
    strains: list[float] = field(default_factory=lambda: [-4e-4, -2e-4, 0.0])
    settle: str = "fire"  # how the "settled" mode settles: fire | md
    configs: list[str] = field(default_factory=list)  # an explicit list (Table 1)
    series: str = ""  # "fill": interstitials fill grains 3, 4, 5, ... in order (Fig. 6)
    n_interstitial: list[int] = field(default_factory=list)  # every placement of each count
    k_ratios: list[float] = field(default_factory=list)  # k1/k2 values (see ratio_reading); empty: the model's
    # How a ratio sets the model (Fig. 7 does not say): "k2" holds k1 and sets k2 = k1 / ratio;
    # "k1" holds k2 and sets k1 = ratio x k2 (with k2 = 1e-5, ratio 1000 is then the paper's parameter set).
    ratio_reading: str = "k2"
    # Named strain windows fitted separately (e.g. {contact = [...], tension = [...]}): the systems run
    # at the union of their strains in one batch, which replaces ``strains``; each row then holds every
    # fitted key once per window (Y1_contact, Y1_paper_tension, ...), the plain keys being the first
    # window's. Empty: one window, ``strains``.
    branches: dict[str, list[float]] = field(default_factory=dict)
    modes: list[str] = field(default_factory=lambda: ["paper", "settled"])
    # Also measure the end columns' tension from the binding alone at each final state (F_binding in each row:
    # settle.binding_tension), one more force evaluation per mode.
    binding_force: bool = False
    figure: str = "y1_vs_c"  # y1_vs_c | y1_mean_vs_ratio | degeneracy

    def validate(self, src):
        super().validate(src)
        choice(self, "settle", ("md", "fire"), src)
        choice(self, "series", ("", "fill"), src)
        choice(self, "figure", ("y1_vs_c", "y1_mean_vs_ratio", "degeneracy"), src)
        choice(self, "ratio_reading", ("k2", "k1"), src)
        for name, window in self.branches.items():
            if not name.isidentifier():
                raise InputError(f"protocol.branches.{name}", window, "a window named by a plain word", src)
            if len(set(window)) < 2 or any(not math.isfinite(e) or e <= -1 for e in window):
                raise InputError(f"protocol.branches.{name}", window, "at least two distinct finite strains > -1", src)
        if self.branches:  # the batch runs at every strain of every window
            self.strains = sorted({float(e) for w in self.branches.values() for e in w})
        if not isinstance(self.binding_force, bool):
            raise InputError("protocol.binding_force", self.binding_force, "true or false", src)
        if not self.modes or any(m not in ("paper", "settled") for m in self.modes):
            raise InputError("protocol.modes", self.modes, "a non-empty list of 'paper' and 'settled'", src)
        if any(r <= 0 for r in self.k_ratios):
            raise InputError("protocol.k_ratios", self.k_ratios, "ratios k1/k2 > 0", src)
        if not (self.configs or self.series or self.n_interstitial):
            raise InputError(
                "protocol.configs",
                self.configs,
                "configurations: configs, series = 'fill' or n_interstitial",
                src,
            )

    def batch_shape(self, scene: Scene) -> tuple[int, int]:
        """One system per configuration x k1/k2 ratio x strain."""
        n = Lattice(scene.assembly.columns, scene.assembly.rows, scene.model.diameter).n
        return len(reproduction_variants(scene)) * len(self.strains), n

    def stages(self, scene: Scene) -> list:
        variants = reproduction_variants(scene)
        _, specs = strain_systems(scene, variants, lambda k: f"protocol.configs[{k}]")
        modes = ["paper" if m == "paper" else self.settle for m in self.modes]
        return settle_stages(scene, self.kind, len(specs), specs[0].n, modes, len(variants))

    def sweep_points(self, scene: Scene) -> list[tuple[dict, dict]] | None:
        """One point per configuration x k1/k2 ratio, each in protocol.configs (and k_ratios)."""
        base = scene.to_dict()
        out = []
        for v in reproduction_variants(scene):
            d = copy.deepcopy(base)
            d["protocol"].update(configs=[v.config], series="", n_interstitial=[])
            extra = {"config": v.config}
            if self.k_ratios:
                d["protocol"]["k_ratios"] = [v.label["k_ratio"]]
                extra["k_ratio"] = v.label["k_ratio"]
            out.append((d, extra))
        return out

    @staticmethod
    def batch_config(scene: dict) -> str | None:
        proto = scene["protocol"]
        if proto["series"] or proto["n_interstitial"] or len(proto["k_ratios"]) > 1 or len(proto["configs"]) != 1:
            return None
        return proto["configs"][0]

    @staticmethod
    def with_configs(scene: dict, configs: list[str]) -> None:
        scene["protocol"]["configs"] = configs

    def validate_assembly(self, scene: Scene) -> None:
        """The counts of interstitials against the interior, and the listed configurations."""
        lattice = Lattice(scene.assembly.columns, scene.assembly.rows, scene.model.diameter)
        n_max = lattice.interior.size
        for n in self.n_interstitial:
            if not 0 <= n <= n_max:
                valid = f"counts from 0 to {n_max} (the interior grains)"
                raise InputError("protocol.n_interstitial", self.n_interstitial, valid, scene.source)
        check_configs(scene, [(f"protocol.configs[{k}]", c) for k, c in enumerate(self.configs)])


def fill_series(lattice: Lattice) -> list[str]:
    """C = 0, 1/N, 2/N, ...: interstitials fill the interior grains in grain order (the paper's Fig. 6)."""
    out = []
    types = np.full(lattice.n, A, dtype=np.int32)
    out.append(format_config(types, lattice))
    for g in lattice.interior:
        types[g] = I
        out.append(format_config(types, lattice))
    return out


def reproduction_variants(scene: Scene) -> list[Variant]:
    proto: ReproduceProtocol = scene.protocol  # type: ignore[assignment]
    asm = scene.assembly
    lattice = Lattice(asm.columns, asm.rows, scene.model.diameter)
    configs = list(proto.configs)
    if proto.series == "fill":
        configs += fill_series(lattice)
    for n in proto.n_interstitial:
        configs += enumerate_configs(lattice, n)
    configs = list(dict.fromkeys(configs))
    ratios = proto.k_ratios or [None]
    out = []
    for r in ratios:
        if r is None:
            model = scene.model
        elif proto.ratio_reading == "k1":
            model = dataclasses.replace(scene.model, k1=r * scene.model.k2)
        else:
            model = dataclasses.replace(scene.model, k2=scene.model.k1 / r)
        ratio = r if r is not None else (model.k1 / model.k2 if model.k2 > 0 else math.inf)
        out += [Variant(c, model, {"k_ratio": ratio, "k1": model.k1, "k2": model.k2}) for c in configs]
    return out


@dataclass
class ReproduceResult:
    """One row per configuration (x k1/k2 ratio), with Y1 settled and in the paper's fixed-time mode."""

    rows: list[dict]
    figure: str
    strains: list[float]
    settle_mode: str
    L0: float
    A0: float
    convention: str = (
        "F is the tension (F_left - F_right) / 2 on the end columns; Y1 by Eq. 15 with L0 the lattice "
        "length and A0 = 2.5 D^2"
    )
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    complete: bool = True
    settle_tolerances: dict = field(default_factory=dict)  # force_tol, kinetic_tol, precision (a note if raised)
    ratio_reading: str = "k2"  # how protocol.k_ratios set the model: "k2" = k1 / ratio or "k1" = ratio x k2

    def part_for(self, config: str, notes: list[str]) -> ReproduceResult:
        """The rows of one configuration of the batch (x k1/k2 ratio), with ``notes`` (a sweep's merged batch split
        into its points)."""
        return dataclasses.replace(self, rows=[r for r in self.rows if r["config"] == config], notes=notes)

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        has_ratio = len({r["k_ratio"] for r in self.rows}) > 1
        head = f"{'k1/k2':>8}  " if has_ratio else ""
        lines = [f"{head}{'config':<22}{'C':>7}{'Y1 settled':>13}{'Y1 paper':>13}{'settled':>9}{'residual':>11}"]
        shown = self.rows if len(self.rows) <= 40 else self.rows[:20] + self.rows[-5:]
        for r in shown:
            ratio = f"{r['k_ratio']:>8.3g}  " if has_ratio else ""
            y1 = "-" if r.get("Y1") is None else f"{r['Y1']:.5g}"
            y1p = "-" if r.get("Y1_paper") is None else f"{r['Y1_paper']:.5g}"
            ok = {True: "yes", False: "NO", None: "-"}[r.get("settled")]
            res = "-" if r.get("residual") is None else f"{r['residual']:.1e}"
            lines.append(f"{ratio}{r['config']:<22}{r['C']:>7.3f}{y1:>13}{y1p:>13}{ok:>9}{res:>11}")
        if len(shown) < len(self.rows):
            lines.insert(21, f"... {len(self.rows) - len(shown)} more rows in results.json ...")
        lines.append(self.convention)
        lines += self.notes
        return "\n".join(lines)

    def write(self, out_dir: Path, scene: Scene) -> None:
        """rows.csv (one row per configuration x ratio, the per-system lists left to results.json) and the figure."""
        keys = [k for k in self.rows[0] if k != "L" and not k.startswith(("F", "settled_each"))]
        io.write_csv(out_dir / "rows.csv", {k: [row.get(k) for row in self.rows] for k in keys})
        if scene.output.plot:
            from ..plots import REPRODUCTION_FIGURES

            REPRODUCTION_FIGURES[self.figure](self, out_dir / f"{self.figure}.png")


def _rest_lengths(scene: Scene, variants, observers, meta: dict) -> np.ndarray:
    """L* per variant (taigran.protocols.rest), or the ones a resumed run had measured."""
    if "L_star" in meta:
        return np.asarray(meta["L_star"], dtype=float)
    from .rest import rest_state

    try:
        with interrupts.redone_on_resume():
            return rest_state(scene, variants, observers).L_star
    except interrupts.RunInterrupted as exc:  # the rest stage takes seconds: a resume runs it again
        exc.state["sim"] = None
        exc.state["meta"] = {"stage": "rest"}
        raise


def reproduce(scene: Scene, observers: list[Attached] | None = None, resume: dict | None = None) -> ReproduceResult:
    """Every configuration x ratio x strain as one batch per mode: the paper's fixed t = 50 and settled."""
    proto: ReproduceProtocol = scene.protocol  # type: ignore[assignment]
    start = time.perf_counter()
    variants = reproduction_variants(scene)
    meta = (resume or {}).get("meta") or {}
    L_star = None
    if proto.strain_origin == "rest":  # each variant's own rest length, measured once before the modes
        L_star = _rest_lengths(scene, variants, observers, meta)
    lattice, specs = strain_systems(scene, variants, lambda k: f"protocol.configs[{k}]", rest=L_star)
    A0 = analysis.A0_PER_D2 * scene.model.diameter**2
    rows = [{"config": v.config, "C": concentration(parse_config(v.config, lattice)), **v.label} for v in variants]
    if L_star is not None:
        for row, L in zip(rows, L_star, strict=True):
            row["L_star"], row["L_star_relative"] = float(L), float(L / lattice.L0 - 1)
    notes = []
    error = None
    done = 0
    if "modes_done" in meta:  # modes finished before the interruption are not run again
        done = meta["modes_done"]
        rows, notes = meta["rows"], meta["notes"]
    for index, mode in enumerate(proto.modes):
        if index < done:
            continue
        settle = "paper" if mode == "paper" else proto.settle
        how = {"paper": f"t = 0..{proto.t_paper:g}", "fire": "FIRE", "md": "MD"}[settle]
        label = f"{scene.scene.name} {mode} mode, {how} ({index + 1} of {len(proto.modes)}, {len(variants)} variants)"
        try:
            m = settle_and_measure(
                scene, specs, settle, observers, resume=resume.get("sim") if resume else None, label=label
            )
        except interrupts.RunInterrupted as exc:
            exc.state["meta"] = {"modes_done": index, "rows": rows, "notes": notes}
            if L_star is not None:
                exc.state["meta"]["L_star"] = [float(x) for x in L_star]
            exc.state["result"] = ReproduceResult(
                rows, proto.figure, list(proto.strains), proto.settle, lattice.L0, A0, complete=False
            )
            raise
        resume = None
        variant = np.array([s.label["variant"] for s in specs])
        suffix = "_paper" if mode == "paper" else ""
        binding = None
        if proto.binding_force and m.positions is not None:
            binding = np.where(np.isfinite(m.F), binding_tension(scene, specs, m.positions), np.nan)
        lengths = system_lengths(lattice, specs)
        for k, row in enumerate(rows):
            sel = variant == k
            row["settled" + suffix] = bool(m.settled[sel].all())
            row["residual" + suffix] = float(np.max(m.residual[sel]))
            # Each system's length and end forces, in the order of ``strains``: what any other reading of
            # F (taigran.readings) is made from.
            row["L"] = lengths[sel].tolist()
            row["settled_each" + suffix] = m.settled[sel].tolist()
            row["F" + suffix] = m.F[sel].tolist()
            row["F_left" + suffix] = m.F_left[sel].tolist()
            row["F_right" + suffix] = m.F_right[sel].tolist()
            if m.F_left_mean is not None:
                row["F_left_mean" + suffix] = m.F_left_mean[sel].tolist()
                row["F_right_mean" + suffix] = m.F_right_mean[sel].tolist()
            if binding is not None:
                row["F_binding" + suffix] = binding[sel].tolist()
        windows = proto.branches or {"": proto.strains}
        for w, (name, window) in enumerate(windows.items()):
            idx = np.flatnonzero(np.isin([s.label["strain"] for s in specs], window))
            sub = [specs[i] for i in idx]
            fits = fit_variants(lattice, sub, m.F[idx], A0, F_right=m.F_right[idx],
                                contacts=None if m.contacts is None else m.contacts[idx],
                                kink_tol=proto.kink_tol)  # fmt: skip
            if mode == "paper" and m.F_mean is not None:  # F never settles at t = 50: Y1 with its interval
                part = dataclasses.replace(m, F=m.F[idx], F_mean=m.F_mean[idx], F_se=m.F_se[idx], F_std=m.F_std[idx])
                for fit, iv in zip(fits, paper_intervals(lattice, sub, part, A0), strict=True):
                    interval = iv["Y1_interval"]
                    fit["interval"] = None if interval is None else interval["interval_95"]
                    fit["determined"] = iv["determined"]
            # The plain keys hold the first (or only) window; each named window has its own too.
            for key_suffix in [suffix] * (w == 0) + ([f"{suffix}_{name}"] if name else []):
                for row, fit in zip(rows, fits, strict=True):
                    row["Y1" + key_suffix] = fit["Y1"]
                    row["slope" + key_suffix] = fit["slope"]
                    row["r2" + key_suffix] = fit["r2"]
                    # Whether the window stays in one regime of F(L), and Eq. 15 on the right end's force.
                    row["regime" + key_suffix] = fit.get("regime")
                    row["crosses_kink" + key_suffix] = fit.get("crosses_kink")
                    row["Y1_right" + key_suffix] = fit.get("Y1_right")
                    if "determined" in fit:  # the paper mode: Y1's 95% interval (time-averaged F) and its verdict
                        row["Y1_interval" + key_suffix] = fit["interval"]
                        row["determined" + key_suffix] = fit["determined"]
            label = f"{mode}" + (f", window {name}" if name else "")
            notes += [f"{label}: {n}" for n in kink_notes(fits)]
        notes += unsettled_notes(m, proto, settle)
        error = error or m.error
    result = ReproduceResult(
        rows=rows,
        figure=proto.figure,
        strains=list(proto.strains),
        settle_mode=proto.settle,
        L0=lattice.L0,
        A0=A0,
        wall_s=time.perf_counter() - start,
        notes=notes,
        settle_tolerances=proto.settle_tolerances(scene.backend.precision),
        ratio_reading=proto.ratio_reading,
    )
    if "note" in result.settle_tolerances:
        result.notes.append(result.settle_tolerances["note"])
    result.error = error
    return result


PROTOCOL = ProtocolSpec("reproduce", ReproduceProtocol, reproduce)

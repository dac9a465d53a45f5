"""``python -m taigran.report``: run the reproduction scenes and write REPRODUCTION.md from them.

Every number in the report comes from the runs it makes; the statements about
the paper's claims are computed from those numbers, not written in advance.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

import taigran
from taigran import io, runner
from taigran.config import scene_from_dict
from taigran.io import atomic_write_text
from taigran.paper import TABLE1_Y1
from taigran.protocols.reproduce import ReproduceResult
from taigran.protocols.strain import WINDOWS as STRAIN_WINDOWS

# Two of the strain protocol's named windows, relative to each system's own rest length L*
# (protocol.strain_origin = "rest"): "contact" around L*, where the touching grains carry the load, and
# "tension" past the strain at which the contacts open, where only the binding holds the strip.
WINDOWS = {name: STRAIN_WINDOWS[name][1] for name in ("contact", "tension")}
WINDOW_OVERRIDES = [
    "protocol.strain_origin=rest",
    "protocol.branches={" + ",".join(f"{k}=[{','.join(repr(e) for e in v)}]" for k, v in WINDOWS.items()) + "}",
]
# (report key, scene, the overrides that make it): Figs. 6 and 7 in both readings of their ratio.
RUNS = (
    ("table1", "table1", []),
    ("sweep_c", "sweep_c", []),
    ("sweep_c_k1", "sweep_c", ["protocol.ratio_reading=k1"]),
    ("sweep_k", "sweep_k", []),
    ("sweep_k_k1", "sweep_k", ["protocol.ratio_reading=k1"]),
    ("degeneracy", "degeneracy", []),
)
SCENES = tuple(key for key, _, _ in RUNS)
# How Y1 is read: which force goes into Eq. 15, per row key stem.
F_READINGS = {"tension": "Y1", "right end": "Y1_right"}


def _fmt(v, spec=".4g") -> str:
    return "-" if v is None else format(v, spec)


def distance_to_paper(rows, key) -> dict:
    """How far one reading of Y1 lies from the paper's Table 1: the rms of log10(ours / paper) over
    the rows where both are positive, the rank correlation over the rows where ours is defined,
    and how many rows have the opposite sign or none."""
    pairs = [(r.get(key), TABLE1_Y1[r["config"]]) for r in rows if r["config"] in TABLE1_Y1]
    defined = [(a, b) for a, b in pairs if a is not None and np.isfinite(a)]
    positive = [(a, b) for a, b in defined if a > 0]
    logs = np.log10([a / b for a, b in positive]) if positive else np.array([])
    rho = _trend([b for _, b in defined], [a for a, _ in defined]) if len(defined) > 2 else None
    return {
        "rows": len(pairs),
        "rms_log10": float(np.sqrt(np.mean(logs**2))) if logs.size else None,
        "median_ratio": float(10 ** np.median(logs)) if logs.size else None,
        "rank_correlation": rho,
        "not_positive": len(defined) - len(positive),
        "undefined": len(pairs) - len(defined),
    }


def _distance_rows(readings: dict[str, tuple[list, str]]) -> list[str]:
    out = [
        "| reading | rows | rms log10(ours / paper) | median ours / paper | rank correlation | sign opposite "
        "| undefined |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, (rows, key) in readings.items():
        d = distance_to_paper(rows, key)
        out.append(
            f"| {name} | {d['rows']} | {_fmt(d['rms_log10'], '.2f')} | {_fmt(d['median_ratio'], '.3g')} | "
            f"{_fmt(d['rank_correlation'], '+.2f')} | {d['not_positive']} | {d['undefined']} |"
        )
    return out


def _trend(xs, ys) -> float:
    """Spearman rank correlation (no SciPy needed)."""
    rx = np.argsort(np.argsort(xs))
    ry = np.argsort(np.argsort(ys))
    return float(np.corrcoef(rx, ry)[0, 1])


def _by_ratio(rows):
    out = {}
    for r in rows:
        out.setdefault(r["k_ratio"], []).append(r)
    return dict(sorted(out.items()))


def _key(stem: str, mode: str, window: str) -> str:
    """The row key of one reading: stem Y1 or Y1_right, mode settled or paper, one window."""
    return f"{stem}{'_paper' if mode == 'paper' else ''}_{window}"


def _undetermined(r: dict, mode: str, window: str) -> bool:
    """A paper-mode fit whose 95% interval includes zero slope (F never settled)."""
    return mode == "paper" and r.get(f"determined_paper_{window}") is False


def _reading(rows, stem: str, mode: str, window: str) -> list[dict]:
    """Rows with one reading's Y1 under "value": None where the fit is undefined and, in the paper
    mode, where its 95% interval includes zero slope (undetermined: F never settled)."""
    out = []
    for r in rows:
        v = r.get(_key(stem, mode, window))
        if _undetermined(r, mode, window):
            v = None
        out.append({**r, "value": v})
    return out


def _y1_cell(r, stem: str, mode: str, window: str) -> str:
    v = r.get(_key(stem, mode, window))
    if _undetermined(r, mode, window):
        lo, hi = r.get(f"Y1_interval_paper_{window}") or (None, None)
        sign = -1 if stem == "Y1_right" else 1  # the right end's reading is the tension's, sign flipped
        lo, hi = sorted((sign * lo, sign * hi)) if lo is not None else (None, None)
        return f"undetermined [{_fmt(lo, '.2g')}, {_fmt(hi, '.2g')}]"
    published = TABLE1_Y1.get(r["config"])
    if v is None or published is None:
        return _fmt(v)
    return f"{v:.4g} ({v / published:.2g} x paper)"


def _regime_short(r, mode: str, window: str) -> str:
    g = r.get(f"regime{'_paper' if mode == 'paper' else ''}_{window}") or "-"
    return "kink" if g.startswith("crosses") else g


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(vals)) if vals else None


def _window_table1(rows, window: str) -> list[str]:
    out = [
        "| configuration | C | L*/L0 - 1 | Y1 paper (published) | settled: Y1 tension | Y1 right end | regime "
        "| t = 50: Y1 tension | Y1 right end | regime |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| `{r['config']}` | {r['C']:.3f} | {_fmt(r.get('L_star_relative'), '.3g')} | "
            f"{_fmt(TABLE1_Y1.get(r['config']))} | {_y1_cell(r, 'Y1', 'settled', window)} | "
            f"{_y1_cell(r, 'Y1_right', 'settled', window)} | {_regime_short(r, 'settled', window)} | "
            f"{_y1_cell(r, 'Y1', 'paper', window)} | {_y1_cell(r, 'Y1_right', 'paper', window)} | "
            f"{_regime_short(r, 'paper', window)} |"
        )
    return out


def _peak(rows) -> str:
    rows = [r for r in rows if r["value"] is not None]
    if len(rows) < 3:
        return "too few defined values to say"
    best = max(rows, key=lambda r: r["value"])
    cs = sorted({r["C"] for r in rows})
    where = "intermediate" if cs[0] < best["C"] < cs[-1] else "end-point"
    return f"max {best['value']:.4g} at C = {best['C']:.3f} ({where})"


def _inner_peak(rows) -> bool | None:
    rows = [r for r in rows if r["value"] is not None]
    if len(rows) < 3:
        return None
    best = max(rows, key=lambda r: r["value"])
    cs = [r["C"] for r in rows]
    return min(cs) < best["C"] < max(cs)


def _compared(d: dict) -> int:
    """Rows of a distance_to_paper result where ours is positive (the log ratio is defined)."""
    return d["rows"] - d["not_positive"] - d["undefined"]


def _verdict(ok: bool | None) -> str:
    return {True: "agrees", False: "does not agree", None: "cannot say"}[ok]


def build_report(records: dict, out_dir: Path, figures: Path, command: str,
                 runs: Path = Path("runs/reproduction")) -> str:  # fmt: skip
    """The report's text from the six runs' records; ``figures`` is named relative to ``out_dir``."""
    # docs/STRENGTH.md sits beside the tracked report; a report written elsewhere names it instead
    strength = "[STRENGTH.md](STRENGTH.md)" if (out_dir / "STRENGTH.md").exists() else "docs/STRENGTH.md"
    date = time.strftime("%Y-%m-%d")
    v = taigran.backend.versions()
    total = sum(r.wall_s for r in records.values())
    t1 = records["table1"].result
    L = [
        "# Reproducing Viridi, Widayani and Khotimah: Table 1, Figures 4, 6 and 7, and the degeneracy map",
        "",
        f"Generated by `{command}` on {date}, {taigran.backend.cpu_threads()} CPU threads, "
        f"taigran {v['taigran']}, Taichi {v['taichi']}, NumPy {v['numpy']}. "
        f"The {len(records)} runs took {total:.1f} s together ("
        + ", ".join(f"{k} {r.wall_s:.1f} s" for k, r in records.items())
        + "). Nothing here is tuned towards the paper's numbers; every statement below is computed from "
        "the tables beside it.",
        "",
        "Beyond the paper: how strong these strips are, pulled past their peak force, and whether a stiff "
        f"placement is also a strong one (the 120 placements at C = 0.2): {strength}.",
        "",
        "## How each number is made",
        "",
        "- **Strains from each system's own rest length.** The binding pulls every strip shorter than the",
        "  touching lattice, by an amount that depends on its configuration and grows with k1 (the L*/L0 - 1",
        "  column). A window fixed relative to the lattice therefore lands on different regimes of F(L) for",
        "  different systems. Here each configuration (x ratio) is first settled with nothing held (FIRE) and",
        "  L* is its end columns' x distance; the strip is then held at L = L* (1 + e).",
        f"- **Two windows**, each fitted separately from one batch: **contact** e = {WINDOWS['contact']} "
        "(around L*, the touching grains carry the load) and",
        f"  **tension** e = {WINDOWS['tension']} (past the opening of the contacts, ~+6e-4 at k1 = 1e-2:",
        "  only the binding holds the strip). Every fit says whether its window stays in one regime",
        "  (`contact`, `gap`, or `kink` when the contact count or the slope changes across it).",
        "- **Two modes**: **t = 50**, the paper's fixed t = 0..50 at dt = 1e-3 (50,000 Gear-5 steps from the",
        "  lattice), with F averaged over t = 40..50 and Y1 given with a 95% interval: a fit whose interval",
        "  includes zero slope is *undetermined* (F never settled), never a large number; **settled**: FIRE",
        "  to a largest residual force of 1e-7.",
        "- **Two readings of F**: the **tension** (F_left - F_right) / 2 on the end columns (positive when",
        "  the strip pulls them inwards; a stiff response gives a positive Y1) and the **right end** alone,",
        "  F_right, the x-force the rest of the strip exerts on the right end column (negative under",
        "  tension). At settlement F_right = -F, so its Y1 is the tension's with the sign flipped: positive",
        "  only where the tension falls as L grows, as on the gap branch.",
        "- **Two readings of the ratio k1/k2** (Figs. 6 and 7): **k2** = k1 / ratio (k1 = 1e-2 held) and",
        "  **k1** = ratio x k2 (k2 = 1e-5 held; ratio 1000 is the paper's parameter set).",
        "- Y1 is Eq. 15, (L0 / A0) sum (F - <F>)^2 / sum (F - <F>)(L - <L>), L0 = 4.330127 D (the lattice",
        "  length), A0 = 2.5 D^2. C is computed from the configuration (Eq. 13, end grains counted as A);",
        "  the paper prints C = 0.2 for `000 10 011 10 000 00`, which has four interstitials (0.267).",
        "- Other interpretation choices (docs/MODEL.md): every pair binds (no cutoff); end columns held in",
        "  x, free in y; affine start; E-E binding k_EE = k1; a dissipative dashpot; the corrected factor",
        "  dt^2 / (2 m) in Eq. 12; an attractive binding.",
        "",
        "## Table 1 and Figure 4: Y1 against C, beside the paper's values",
        "",
    ]
    readings = {}
    for w in WINDOWS:
        L += [f"### Window {w}", "", *_window_table1(t1.rows, w), ""]
        for mode, mode_name in (("settled", "settled"), ("paper", "t = 50")):
            for f_name, stem in F_READINGS.items():
                readings[f"{w} window, {mode_name}, F = {f_name}"] = (
                    [{**r, "_v": r["value"]} for r in _reading(t1.rows, stem, mode, w)],
                    "_v",
                )
    L += [f"![Y1 against C for Table 1 (contact window)]({figures.name}/table1_y1_vs_c.png)", ""]
    L += [
        "Distance of each reading to Table 1 (rms of log10(ours / paper) over the rows where ours is",
        "positive; rank correlation over the rows where ours is defined, +1 = the paper's order of the",
        "six configurations; undetermined and undefined values count as undefined):",
        "",
        *_distance_rows(readings),
        "",
    ]
    best = min(
        ((k, distance_to_paper(rows, key)) for k, (rows, key) in readings.items()),
        key=lambda kv: (kv[1]["rms_log10"] is None, kv[1]["rms_log10"] or 0.0),
    )
    if best[1]["rms_log10"] is not None:
        L += [
            f"The closest reading is *{best[0]}*: rms log10 distance {best[1]['rms_log10']:.2f} (a typical "
            f"factor {10 ** best[1]['rms_log10']:.3g}), median ours / paper {best[1]['median_ratio']:.3g}, rank "
            f"correlation {_fmt(best[1]['rank_correlation'], '+.2f')}, over {_compared(best[1])} of the six rows.",
            "",
        ]

    claims = []
    for w in WINDOWS:
        for f_name, stem in F_READINGS.items():
            for mode, mode_name in (("settled", "settled"), ("paper", "t = 50")):
                rows = _reading(t1.rows, stem, mode, w)
                claims.append(("maximum of Y1 at an intermediate C (Table 1)", w, f_name, mode_name, "-",
                               _verdict(_inner_peak(rows)), _peak(rows)))  # fmt: skip

    L += ["## Figure 6: Y1 against C for k1/k2 = 10, 100, 1000", ""]
    L += [f"![Y1 against C per ratio (contact window)]({figures.name}/sweep_c_y1_vs_c.png)", ""]
    L += ["| ratio reading | window | F | k1/k2 | settled | t = 50 |", "|---|---|---|---|---|---|"]
    for key, reading in (("sweep_c", "k2"), ("sweep_c_k1", "k1")):
        for w in WINDOWS:
            for f_name, stem in F_READINGS.items():
                for ratio, rows in _by_ratio(records[key].result.rows).items():
                    s_rows, p_rows = _reading(rows, stem, "settled", w), _reading(rows, stem, "paper", w)
                    L.append(f"| {reading} | {w} | {f_name} | {ratio:g} | {_peak(s_rows)} | {_peak(p_rows)} |")
    L.append("")

    L += ["## Figure 7: <Y1> over the C series against k1/k2", ""]
    L += [f"![mean Y1 against k1/k2 (contact window)]({figures.name}/sweep_k_y1_mean_vs_ratio.png)", ""]
    L += ["| ratio reading | window | F | " + " | ".join(f"{r:g}" for r in _by_ratio(records["sweep_k"].result.rows))
          + " | rank correlation |", "|---" * (4 + len(_by_ratio(records["sweep_k"].result.rows))) + "|"]  # fmt: skip
    for key, reading in (("sweep_k", "k2"), ("sweep_k_k1", "k1")):
        groups = _by_ratio(records[key].result.rows)
        for w in WINDOWS:
            for f_name, stem in F_READINGS.items():
                means = [_mean(r["value"] for r in _reading(g, stem, "settled", w)) for g in groups.values()]
                ok = [(x, m) for x, m in zip(groups, means, strict=True) if m is not None]
                rho = _trend([x for x, _ in ok], [m for _, m in ok]) if len(ok) > 2 else None
                L.append(f"| {reading} | {w} | {f_name} | " + " | ".join(_fmt(m) for m in means)
                         + f" | {_fmt(rho, '+.2f')} |")  # fmt: skip
                claims.append(("<Y1> rises with k1/k2 (Fig. 7)", w, f_name, "settled", reading,
                               _verdict(None if rho is None else rho > 0.5),
                               f"rank correlation {_fmt(rho, '+.2f')}"))  # fmt: skip
    L += ["", "(settled; the means are over the configurations whose fit is defined)", ""]

    dg = records["degeneracy"].result
    L += ["## Degeneracy: every placement at fixed C (proposed by the paper, not done there)", ""]
    L += [f"{len(dg.rows)} configurations at C = " + ", ".join(sorted({f"{r['C']:.3f}" for r in dg.rows})) + ".", ""]
    L += ["| window | F | min | median | max | distinct (4 digits) | windows crossing a kink |", "|---" * 7 + "|"]
    for w in WINDOWS:
        kinks = sum(1 for r in dg.rows if (r.get(f"regime_{w}") or "").startswith("crosses"))
        for f_name, stem in F_READINGS.items():
            Y = np.array([r["value"] for r in _reading(dg.rows, stem, "settled", w) if r["value"] is not None])
            if not Y.size:
                continue
            distinct = len(np.unique(np.round(Y, 4)))
            L.append(f"| {w} | {f_name} | {Y.min():.4g} | {np.median(Y):.4g} | {Y.max():.4g} | {distinct} | "
                     f"{kinks} of {len(dg.rows)} |")  # fmt: skip
            claims.append(("degeneracy: placements at one C differ (settled)", w, f_name, "settled", "-",
                           _verdict(distinct > 1), f"{distinct} distinct values"))  # fmt: skip
    L += ["", f"![degeneracy (contact window)]({figures.name}/degeneracy_degeneracy.png)", ""]

    L += [
        "## The paper's claims, judged per window and reading",
        "",
        "| claim | window | F | mode | ratio reading | taigran | from |",
        "|---|---|---|---|---|---|---|",
        *[f"| {c} | {w} | {f} | {m} | {r} | {v} | {why} |" for c, w, f, m, r, v, why in claims],
        "",
        "- One interstitial alone changes nothing: I differs from A only in its binding to other I, so",
        "  `000 10 000 00 000 00` gives exactly the all-adhesive Y1.",
        "- The figures show the contact window (settled solid, t = 50 dashed); every other number is in the",
        f"  tables above and in each run's results.json under {runs.as_posix()}/.",
        "",
    ]
    return "\n".join(L) + "\n"


EPILOG = """\
Where it writes:
  --runs DIR (default runs/reproduction): each scene's full outputs, in DIR/KEY/ for the keys
      table1, sweep_c, sweep_c_k1, sweep_k, sweep_k_k1, degeneracy.
  --out DIR (default: the --runs folder): REPRODUCTION.md and its figures (DIR/reproduction/*.png).
      The tracked docs/REPRODUCTION.md is written only when asked: --out docs. An earlier
      REPRODUCTION.md in DIR is replaced, and the last line says so.

Rerunning after Ctrl-C: a run whose folder holds complete results of the same scene (the same
overrides) is reused, not run again; the run that was interrupted continues from its checkpoint
(as python -m taigran.scene --resume DIR would); a folder holding another scene's run is run
again. --rerun runs every scene again from the start.

The verdict (--readings): the space of readings of the paper (taigran.readings: 6,072 readings of 16
simulations, sweeps/readings.toml, and Figs. 6 and 7 under the best of them) runs as sweeps into
--runs DIR/readings/ (in this process with --workers 0, else on that many Dask workers), then its
section of REPRODUCTION.md in --out is written (the rest of the file kept; a plain report keeps
the section). A rerun after Ctrl-C runs only the points not finished; --rerun runs them all again.

Exit status: 0 written, 2 bad input, 3 a simulation diverged, 130 interrupted.
"""
FIGURES = "reproduction"  # the figures' folder inside --out (docs/reproduction/ for the tracked report)


def _differences(scene, stored: dict) -> list[str]:
    """The dotted keys where a stored scene dict differs from ``scene`` (canonical forms, as --resume
    compares them); ["scene"] where the stored one cannot be read as a scene at all."""
    try:
        other = scene_from_dict(stored, "results.json")
    except taigran.InputError:
        return ["scene"]
    canon = lambda sc: json.loads(io.canonical_json(sc.to_dict()))  # noqa: E731
    return runner.scene_differences(canon(scene), canon(other))


def _shown(keys: list[str]) -> str:
    return ", ".join(keys[:5]) + (f" and {len(keys) - 5} more" if len(keys) > 5 else "")


def _finished(folder: Path, scene) -> tuple[taigran.RunRecord | None, str]:
    """The record of a finished run of ``scene`` in ``folder`` (None if there is none to reuse), and
    why not in words ("" when there is simply nothing there). Finished: results.json whole, not
    marked incomplete, of the same scene, and the figure the report copies is beside it."""
    try:
        data = json.loads((folder / runner.RESULTS).read_text())
    except FileNotFoundError:
        return None, ""
    except (OSError, ValueError) as exc:
        return None, f"its {runner.RESULTS} cannot be read ({exc})"
    if not isinstance(data, dict) or not isinstance(data.get("scene"), dict):
        return None, f"its {runner.RESULTS} holds no scene"
    if data.get("complete", True) is False:
        return None, "its run did not finish"
    diff = _differences(scene, data["scene"])
    if diff:
        return None, f"it holds a run of another scene (it differs at {_shown(diff)})"
    known = {f.name for f in dataclasses.fields(ReproduceResult)}
    try:
        result = ReproduceResult(**{k: v for k, v in data.items() if k in known})
    except TypeError as exc:
        return None, f"its {runner.RESULTS} is not a reproduction run's ({exc})"
    if not (folder / f"{result.figure}.png").is_file():
        return None, f"its figure {result.figure}.png is missing"
    record = taigran.RunRecord(scene, result, folder, float(data.get("wall_s") or 0.0), str(data.get("arch", "")),
                               data.get("versions") or {})  # fmt: skip
    return record, ""


def _resumable(folder: Path, scene) -> tuple[bool, str]:
    """Whether ``folder`` holds an interrupted run of ``scene`` to resume (its checkpoint), and why
    not in words. A checkpoint that cannot be read is an InputError (exit 2) naming it."""
    if not (folder / runner.CHECKPOINT).is_file():
        return False, ""
    try:
        stored, _ = runner.load_checkpoint(folder)
    except taigran.InputError as exc:
        raise taigran.InputError(
            "--runs", str(folder), f"a folder whose interrupted run can be resumed ({exc.valid}); --rerun starts it "
            "again"
        ) from None  # fmt: skip
    diff = _differences(scene, stored.to_dict())
    if diff:
        return False, f"its interrupted run is of another scene (it differs at {_shown(diff)})"
    return True, ""


def _diverged(record: taigran.RunRecord) -> str | None:
    """The note of a finished run in which a system diverged, if any (its numbers are null)."""
    return next((n for n in record.result.notes if "DIVERGED" in str(n)), None)


def run_one(key: str, name: str, overrides: list[str], folder: Path, rerun: bool = False) -> tuple:
    """One of the report's runs into ``folder``: (its RunRecord, "reused", "resumed" or "run").

    Without ``rerun`` a finished run of the same scene is reused and an interrupted one resumed
    from its checkpoint (``taigran.run_scene(resume=folder)``); anything else in the folder is
    replaced (``force``: the files its manifest lists)."""
    scene = taigran.load_scene(name, overrides)
    why = ""
    if not rerun:
        record, why = _finished(folder, scene)
        if record is not None:
            print(f"{key}: reusing the finished run in {folder}/", file=sys.stderr)
            return record, "reused"
        resumable, why_not = _resumable(folder, scene)
        if resumable:
            print(f"{key}: resuming the interrupted run in {folder}/ from its checkpoint", file=sys.stderr)
            return taigran.run_scene(None, resume=folder), "resumed"
        why = why_not or why
    print(f"{key}: running{f' again ({folder}/: {why})' if why else ''} ...", file=sys.stderr)
    return taigran.run_scene(scene, out=folder, force=True), "run"


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m taigran.report`` (the docs' CLI page is generated from it)."""
    p = argparse.ArgumentParser(prog="python -m taigran.report", description=__doc__, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--runs", default="runs/reproduction", metavar="DIR",
                   help="folder for each scene's full outputs (default runs/reproduction)")  # fmt: skip
    p.add_argument("--out", metavar="DIR",
                   help="folder for REPRODUCTION.md and its figures (default: the --runs folder; --out docs "
                        "rewrites the tracked docs/REPRODUCTION.md)")  # fmt: skip
    p.add_argument("--rerun", action="store_true",
                   help="run every scene again from the start instead of reusing finished runs and resuming an "
                        "interrupted one")  # fmt: skip
    p.add_argument("--set", nargs="+", action="extend", default=[], dest="overrides", metavar="KEY=VALUE",
                   help="overrides applied to every scene (e.g. protocol.strains=[-2e-4,0])")  # fmt: skip
    p.add_argument("--readings", action="store_true",
                   help="run the space of readings; write the verdict section of REPRODUCTION.md instead")  # fmt: skip
    p.add_argument("--workers", type=int, metavar="N",
                   help="with --readings: Dask workers (default: the cores here); 0: in this process")  # fmt: skip
    return p


def keeping_the_verdict(text: str, target: Path) -> str:
    """The plain report's ``text`` with the verdict's section of the REPRODUCTION.md it replaces (``target``), if
    that has one: the section is ``--readings``'s own run's."""
    from .readings import section_of, splice

    kept = section_of(target.read_text(encoding="utf-8")) if target.exists() else None
    return text if kept is None else splice(text, kept)


def readings_main(args, p: argparse.ArgumentParser) -> int:
    """``--readings``: run the space (taigran.readings.run_space) and splice its verdict into REPRODUCTION.md."""
    from . import readings
    from .backend import available_cores
    from .sweep.driver import SweepInterrupted

    if args.overrides:
        print("taigran: error: --set applies to the report's scenes, not to --readings (its space is declared in "
              "sweeps/readings.toml)", file=sys.stderr)  # fmt: skip
        return 2
    if args.workers is not None and args.workers < 0:
        print(
            f"taigran: error: --workers = {args.workers}: 0 (in this process) or a number of workers", file=sys.stderr
        )
        return 2
    runs = Path(args.runs)
    out = Path(args.out) if args.out else runs
    root = runs / "readings"
    if args.rerun and root.exists():
        shutil.rmtree(root)
    workers = available_cores() if args.workers is None else args.workers
    try:
        result = readings.run_space(root, workers)
        figures = out / FIGURES
        figures.mkdir(parents=True, exist_ok=True)
        readings.plot_verdict(result.pop("_values"), result.pop("_table"), figures / readings.FIGURE)
    except taigran.InputError as exc:
        print(f"taigran: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # SweepInterrupted from a sweep; a bare one between them
        if not isinstance(exc, SweepInterrupted):
            print(f"\ntaigran: readings interrupted; the finished points are kept in {root}/: rerun the same "
                  "command to go on", file=sys.stderr)  # fmt: skip
            return 130
        print(f"\ntaigran: readings interrupted: {exc.complete:,} of {exc.points:,} points complete in {exc.root}/; "
              "rerun the same command to go on", file=sys.stderr)  # fmt: skip
        return 130
    except OSError as exc:
        print(f"taigran: error: the verdict cannot be written to {out}/ ({runner.os_error_reason(exc)})",
              file=sys.stderr)  # fmt: skip
        return 2
    command = " ".join(
        ["python -m taigran.report --readings"]
        + ([f"--runs {args.runs}"] if args.runs != p.get_default("runs") else [])
        + ([f"--out {args.out}"] if args.out else [])
    )
    when = f"{time.strftime('%Y-%m-%d')}, {taigran.backend.cpu_threads()} CPU threads, {workers} workers"
    block = readings.verdict_markdown(result, f"{FIGURES}/{readings.FIGURE}", command, when)
    target = out / "REPRODUCTION.md"
    try:
        existing = target.read_text(encoding="utf-8") if target.exists() else None
        atomic_write_text(target, readings.splice(existing, block))
    except OSError as exc:
        print(f"taigran: error: {target} cannot be written ({runner.os_error_reason(exc)})", file=sys.stderr)
        return 2
    best = result["rows"].get("best_magnitude")
    p_value = result["look_elsewhere"]["positive"]["p"]
    shown = "-" if p_value is None else f"{p_value:.3g}"
    print(f"readings: {result['readings']:,} in {root}/ ({result['wall_s']:.0f} s); closest in magnitude: "
          f"{'-' if best is None else best['name']}; look-elsewhere p = {shown}")  # fmt: skip
    print(f"wrote the verdict's section of {target} and {figures / readings.FIGURE}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if args.readings:
        return readings_main(args, p)
    if args.workers is not None:
        print("taigran: error: --workers goes with --readings (the report's own runs are one batch each)",
              file=sys.stderr)  # fmt: skip
        return 2
    runs = Path(args.runs)
    out = Path(args.out) if args.out else runs
    figures = out / FIGURES
    records, how = {}, {}
    try:
        for key, name, extra in RUNS:
            overrides = [*WINDOW_OVERRIDES, *extra, *args.overrides]
            records[key], how[key] = run_one(key, name, overrides, runs / key, args.rerun)
            note = _diverged(records[key])
            if note is not None:
                print(f"taigran: the simulation diverged in {key} ({runs / key}/): {note}; the report needs every "
                      "run whole (--rerun after changing the overrides)", file=sys.stderr)  # fmt: skip
                return 3
        figures.mkdir(parents=True, exist_ok=True)
        for key, record in records.items():
            fig = record.result.figure
            shutil.copy(runs / key / f"{fig}.png", figures / f"{key}_{fig}.png")
    except taigran.InputError as exc:
        print(f"taigran: error: {exc}", file=sys.stderr)
        return 2
    except taigran.SimulationDiverged as exc:
        print(f"taigran: the simulation diverged in {key} ({runs / key}/): {exc}", file=sys.stderr)
        return 3
    except OSError as exc:
        print(f"taigran: error: the report's figures cannot be written to {figures}/ ({runner.os_error_reason(exc)})",
              file=sys.stderr)  # fmt: skip
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C / SIGTERM: the run in progress left its checkpoint
        finished = getattr(exc, "record", None)  # the stop came as a run's results were written whole
        done = ", ".join([*records, *([key] if finished is not None else [])]) or "none"
        where = getattr(exc, "out_dir", None)
        resume = (f"; {where}/ resumes from its checkpoint (as python -m taigran.scene --resume {where} would)"
                  if where else "")  # fmt: skip
        print(f"\ntaigran: report interrupted; finished runs: {done}; REPRODUCTION.md not written; rerun the same "
              f"command to go on (the finished runs are reused){resume}", file=sys.stderr)  # fmt: skip
        return 130
    command = " ".join(
        ["python -m taigran.report"]
        + ([f"--runs {args.runs}"] if args.runs != p.get_default("runs") else [])
        + ([f"--out {args.out}"] if args.out else [])
        + (["--set", *args.overrides] if args.overrides else [])
    )
    target = out / "REPRODUCTION.md"
    existed = target.exists()
    text = keeping_the_verdict(build_report(records, out, figures, command, runs), target)
    try:
        atomic_write_text(target, text)
    except OSError as exc:
        print(f"taigran: error: {target} cannot be written ({runner.os_error_reason(exc)})", file=sys.stderr)
        return 2
    counts = ", ".join(f"{sum(1 for h in how.values() if h == w)} {w}" for w in ("reused", "resumed", "run"))
    print(f"runs: {counts} ({sum(r.wall_s for r in records.values()):.1f} s of runs) in {runs}/")
    print(f"wrote {target}{' (replacing the earlier one)' if existed else ''} and {len(records)} figures in {figures}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())

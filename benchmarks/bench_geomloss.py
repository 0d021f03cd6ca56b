"""otsil's multiscale Sinkhorn (the ``auto`` solver) against GeomLoss on CPU, same problems.

The problems, the references and otsil's runs are ``bench_transport``'s own (its
``problem`` builder and its ``--one`` subprocess runner, unchanged); this script
adds GeomLoss ``SamplesLoss("sinkhorn", p=2)`` runs, each in its own subprocess of a
separate virtualenv (torch, geomloss and pykeops are never otsil dependencies, and
must not be in the project's Python: POT imports torch when it is there)::

    python -m venv /tmp/geomloss-venv
    /tmp/geomloss-venv/bin/pip install torch==2.13.0 numpy scipy
    /tmp/geomloss-venv/bin/pip install geomloss pykeops
    nice -n 10 python benchmarks/bench_geomloss.py [--reuse-reference] [--problems ...]

(``GEOMLOSS_VENV`` overrides the venv's path.)

**Same entropic problem.** otsil's kernel is ``exp(−|x − y|²/σ²)`` with positions in
pixels and ε = σ² (σ = ``blur``, default 1 px). GeomLoss' cost is ``|u − v|²/2`` and its
kernel ``exp(−|u − v|²/(2 blur_g²))``; with ``u = x/res`` (the unit square) the two
kernels, hence the two entropic plans, coincide for ``blur_g = σ/(√2·res)``. Its
values and potentials are then in units of ``|u − v|²/2``: pixel² = ``2·res²`` × them,
and a gradient w.r.t. ``u`` becomes otsil's ``∂/∂x_i Σ P_ij |x_i − y_j|²`` (=
``2 a_i (x_i − ŷ_i)``) after multiplying by ``2·res``.

**What is compared.** ``debias=False`` rows: GeomLoss' gradient is then that of
OT_ε(a, b) = ⟨a, f⟩ + ⟨b, g⟩, whose x-derivative is ``a_i (u_i − ŷ_i)`` with ŷ the
barycentre of the row-normalised plan ``π_ij ∝ b_j exp((g_j − C_ij)/ε)`` (the last
extrapolation detaches the other side) — the same plan-fixed gradient otsil reports.
Its value OT_ε includes ε·KL(P‖a⊗b), otsil's ``cost`` does not (it is ⟨C, P⟩), so the
*plan cost* column rebuilds GeomLoss' plan from its returned potentials (rows
normalised, as its gradient does; dense where N·M ≤ 4·10⁸, else on a window of
±``WINDOW`` px around each ŷ_i, whose edge mass is reported) and the *value* column is
GeomLoss' own number. ``debias=True`` rows (GeomLoss' default, the Sinkhorn
divergence S_ε) use its value as the cost estimate; their gradient is S_ε's, not a
plan's. Accuracy is measured exactly as in ``bench_transport``: cost relative error
and gradient cosine after a 1.5 px Gaussian on the pixel grid, against POT's exact
``emd`` where affordable, else otsil's converged finest solution (blur 0.5 px, tol 1e-3).
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

import _common  # noqa: E402
import bench_transport  # noqa: E402
from _common import smoothed  # noqa: E402

RES_DIR = Path("/tmp/otsil_bench_geomloss")
VENV = Path(os.environ.get("GEOMLOSS_VENV", "/tmp/geomloss-venv"))
WORKER = Path(__file__).with_name("_geomloss_worker.py")
#: Seconds a GeomLoss run may take (worker start-up and KeOps warm-up included).
CAP = 150.0
#: Half-width (pixels) of the window the plan cost is rebuilt on for large problems
#: (the worker's ``plan_cost`` default).
WINDOW = 10
#: The issue's accuracy bar: cost relative error and smoothed-gradient cosine.
BAR = (0.01, 0.99)
PROBLEMS = [
    "pts10k_px_overlap",
    "pts5k_px_disjoint",
    "pts50k_px1024",
    "px_px_256",
    "px_px_512",
    "px_px_1024",
]

#: (label, config, largest N·M it is run on, label that must have finished first on the
#: same problem). ``online`` (KeOps, no truncation) and ``tensorized`` (dense torch) are
#: quadratic: measured here, KeOps' CPU reductions run at ~1e8 pairs/s, so above ~3e8 pairs
#: they cannot finish within CAP. A variant that costs more than one that timed out
#: (larger scaling, wider truncation, finer clusters) is not run after it.
MS = "multiscale"
CONFIGS = [
    ("multiscale s=0.3", dict(backend=MS, scaling=0.3), math.inf, None),
    ("multiscale s=0.5", dict(backend=MS, scaling=0.5), math.inf, "multiscale s=0.3"),
    ("multiscale s=0.7", dict(backend=MS, scaling=0.7), math.inf, "multiscale s=0.5"),
    (
        "multiscale s=0.7 truncate=10",
        dict(backend=MS, scaling=0.7, truncate=10),
        math.inf,
        "multiscale s=0.7",
    ),
    (
        "multiscale s=0.7 debias",
        dict(backend=MS, scaling=0.7, debias=True),
        math.inf,
        "multiscale s=0.7",
    ),
    ("online (KeOps) s=0.5", dict(backend="online", scaling=0.5), 3e8, None),
    ("tensorized s=0.5", dict(backend="tensorized", scaling=0.5), 2.2e8, None),
    # Tried once, left out of the default run to keep it under the hour (pass --configs):
    ("multiscale s=0.5 float32", dict(backend=MS, scaling=0.5, dtype="float32"), -1, None),
    ("multiscale s=0.7 cluster/2", dict(backend=MS, scaling=0.7, cluster_div=2), -1, None),
]


def otsil_blur() -> float:
    """otsil's default blur σ in pixels (ε = σ² pixel² at p = 2)."""
    from otsil.ot import solve_multiscale

    return float(inspect.signature(solve_multiscale).parameters["blur"].default)


def geomloss_config(cfg: dict, res: int, x, y, dtype: str) -> dict:
    """The worker's config: blur and cluster scale in unit-square units (see module doc)."""
    out = dict(debias=False, truncate=5, cluster_scale=None)
    out.update({k: v for k, v in cfg.items() if k != "cluster_div"})
    out.setdefault("dtype", dtype)
    out["blur"] = otsil_blur() / (math.sqrt(2) * res)
    out["eps_px"] = otsil_blur() ** 2
    if "cluster_div" in cfg:  # GeomLoss' own default divided: diameter / (√D · 2000^(1/D))
        lo = np.minimum(x.min(0), y.min(0)) / res
        hi = np.maximum(x.max(0), y.max(0)) / res
        out["cluster_scale"] = float(np.linalg.norm(hi - lo) / (math.sqrt(2) * math.sqrt(2000)))
        out["cluster_scale"] /= cfg["cluster_div"]
    return out


def run_geomloss(name: str, label: str, cfg: dict, x, a, y, b, res: int) -> dict:
    """One GeomLoss solve in the venv (float64, float32 if float64 fails); a dict."""
    RES_DIR.mkdir(exist_ok=True)
    src = RES_DIR / f"{name}.npz"
    if not src.exists():
        np.savez(src, x=x, a=a, y=y, b=b, res=res)
    tag = label.replace(" ", "_").replace("/", "-").replace("(", "").replace(")", "")
    failure = ""
    for dtype in [cfg["dtype"]] if "dtype" in cfg else ["float64", "float32"]:
        out = RES_DIR / f"{name}__{tag}__{dtype}.npz"
        out.unlink(missing_ok=True)
        wcfg = geomloss_config(cfg, res, x, y, dtype)
        dtype = wcfg["dtype"]
        cmd = [str(VENV / "bin" / "python"), str(WORKER), str(src), json.dumps(wcfg), str(out)]
        try:
            proc = subprocess.run(cmd, timeout=CAP, capture_output=True, text=True)
        except subprocess.TimeoutExpired:
            return {"skipped": f"timeout {CAP:.0f} s ({dtype})"}
        if proc.returncode == 0:
            d = np.load(out)
            r = {k: d[k] for k in d.files}
            r["dtype"] = dtype
            return r
        failure = ((proc.stderr.strip().splitlines() or ["?"])[-1])[:80]
    return {"skipped": failure}


def smoothed_cos(x, g, gr, res) -> float:
    u, v = smoothed(x, g, res), smoothed(x, gr, res)
    return float(u @ v / np.linalg.norm(u) / np.linalg.norm(v))


def reference(name: str, n: int, m: int, reuse: bool) -> tuple[str, dict]:
    """bench_transport's reference for a problem: exact emd if affordable, else finest."""
    ref_solver = "emd" if n * m <= 10500**2 else "reference_finest"
    path = RES_DIR / f"{name}__{ref_solver}.json"
    if reuse and path.exists():
        return ref_solver, json.loads(path.read_text())
    return ref_solver, _common.subprocess_run(
        bench_transport.__file__, RES_DIR, name, ref_solver, 900
    )


def main():
    global CAP
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", nargs="*", default=PROBLEMS)
    ap.add_argument("--configs", nargs="*", help="labels of CONFIGS to run (default: all)")
    ap.add_argument("--reuse-reference", action="store_true", help="reuse saved references")
    ap.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md")
    ap.add_argument("--cap", type=float, default=CAP, help="wall seconds per GeomLoss run")
    args = ap.parse_args()
    CAP = args.cap
    if not (VENV / "bin" / "python").exists():
        sys.exit(f"no GeomLoss venv at {VENV}: see this script's docstring (or set GEOMLOSS_VENV)")
    if args.configs:
        configs = [(c[0], c[1], math.inf, None) for c in CONFIGS if c[0] in args.configs]
    else:
        configs = [c for c in CONFIGS if c[2] >= 0]
    sigma = otsil_blur()
    rows, verdicts = [], []
    for name in args.problems:
        x, y, res, p, desc = bench_transport.problem(name)
        a, b = np.full(len(x), 1 / len(x)), np.full(len(y), 1 / len(y))
        n, m = len(x), len(y)
        ref_solver, ref = reference(name, n, m, args.reuse_reference)
        if "skipped" in ref:
            print(name, "reference failed:", ref["skipped"], flush=True)
            continue
        gr = np.asarray(ref["grad"])
        base = dict(problem=desc, n=n, m=m, ref=ref_solver)
        o = _common.subprocess_run(bench_transport.__file__, RES_DIR, name, "auto", 300)
        if "skipped" in o:
            rows.append(dict(base, solver="otsil auto", note=o["skipped"]))
        else:
            rows.append(
                dict(
                    base,
                    solver=f"otsil auto (blur {sigma:g} px)",
                    seconds=o["seconds"],
                    cpu=o["cpu"],
                    peak_mib=o["peak_mib"],
                    cost_rel=o["cost"] / ref["cost"] - 1,
                    value_rel=math.nan,
                    cos=smoothed_cos(x, np.asarray(o["grad"]), gr, res),
                    marg=o["error"],
                    ring=0.0,
                    dtype="float64",
                )
            )
        print(rows[-1], flush=True)
        mine = [rows[-1]]
        done = set()
        for label, cfg, max_pairs, after in configs:
            row = dict(base, solver="GeomLoss " + label)
            if n * m > max_pairs:
                rows.append(dict(row, note=f"not run: N·M = {n * m:.1e} > {max_pairs:.0e}"))
                continue
            if after is not None and after not in done:
                rows.append(dict(row, note=f"not run: the cheaper '{after}' did not finish"))
                continue
            r = run_geomloss(name, label, cfg, x, a, y, b, res)
            if "skipped" not in r:
                done.add(label)
            if "skipped" in r:
                rows.append(dict(row, note=r["skipped"]))
                print(rows[-1], flush=True)
                continue
            grad = np.asarray(r["grad"], float) * 2 * res
            value = float(r["value"]) * 2 * res**2
            if "plan_cost" in r:
                cost, marg, ring = (float(r[k]) for k in ("plan_cost", "marg", "ring"))
            else:
                cost, marg, ring = value, math.nan, math.nan
            row.update(
                seconds=float(r["seconds"]),
                cpu=float(r["cpu"]),
                peak_mib=float(r["peak_mib"]),
                cost_rel=cost / ref["cost"] - 1,
                value_rel=value / ref["cost"] - 1,
                cos=smoothed_cos(x, grad, gr, res),
                marg=marg,
                ring=ring,
                dtype=r["dtype"],
            )
            rows.append(row)
            mine.append(row)
            print(row, flush=True)
        verdicts.append(verdict(desc, mine))
    body = table(rows, sigma) + "\n\n" + "\n".join(f"- {v}" for v in verdicts)
    print(body)
    if not args.no_write:
        from _results import write_section

        write_section("bench_geomloss", body)


def meets(r) -> bool:
    return abs(r["cost_rel"]) <= BAR[0] and r["cos"] >= BAR[1]


def verdict(desc: str, rows: list[dict]) -> str:
    """One sentence: who is ahead at equal accuracy (the issue's bar) on this problem."""
    ours, peers = rows[0], rows[1:]
    if "cost_rel" not in ours:
        return f"{desc}: otsil's run failed ({ours.get('note')}); no verdict."
    if not peers:
        return f"{desc}: no GeomLoss configuration finished within {CAP:.0f} s; otsil is ahead."
    ok = [r for r in peers if meets(r)]
    acc = (
        f"otsil {ours['cpu']:.3f} CPU s / {ours['seconds']:.3f} s wall, "
        f"cost {ours['cost_rel']:+.2%}, cos {ours['cos']:.4f}"
    )
    if not ok:
        best = max(peers, key=lambda r: r["cos"])
        return (
            f"{desc}: otsil is ahead ({acc}); no GeomLoss configuration reached the bar "
            f"(|cost err| ≤ 1 %, cos ≥ 0.99) — its most accurate, {best['solver']}, took "
            f"{best['cpu']:.2f} CPU s for cost {best['cost_rel']:+.2%}, cos {best['cos']:.4f}."
        )
    fast = min(ok, key=lambda r: r["cpu"])
    ratio = fast["cpu"] / ours["cpu"]
    who = "otsil is ahead" if ratio > 1 else "GeomLoss is ahead"
    return (
        f"{desc}: {who} — {acc}; fastest GeomLoss at the bar, {fast['solver']}, "
        f"{fast['cpu']:.3f} CPU s / {fast['seconds']:.3f} s wall, cost {fast['cost_rel']:+.2%}, "
        f"cos {fast['cos']:.4f} ({ratio:.1f}× otsil's CPU time)."
    )


def table(rows: list[dict], sigma: float) -> str:
    lines = [
        f"otsil's `auto` solver (`solve_multiscale`, blur σ = {sigma:g} px, ε = σ² px²) vs "
        "GeomLoss 0.3.1 `SamplesLoss('sinkhorn', p=2, blur=σ/(√2·res), debias=False)` (unless "
        "the row says debias; float64 unless it says float32) on unit-square coordinates "
        "(the same entropic kernel exp(−|x−y|²/σ²)), torch 2.13 CPU, 2 threads, "
        f"pykeops 2.3; each run its own subprocess, GeomLoss capped at {CAP:.0f} s, KeOps "
        "compiled and warmed on a sub-problem before timing. *cost err*: relative error of the "
        "plan's transport cost ⟨C, P⟩ (GeomLoss: its plan rebuilt from its potentials, rows "
        "normalised as its gradient does; `debias` row: its value S_ε); *value err*: GeomLoss' "
        "returned value OT_ε (includes ε·KL). *cos*: gradient cosine after the 1.5 px Gaussian. "
        "*marg*: L1 error of the plan's target marginal (otsil: its reported `error`). *ring*: "
        f"plan mass on the edge of the ±{WINDOW} px window the plan cost was rebuilt on (blank: "
        "dense). Reference as in bench_transport: `emd` exact, `reference_finest` = otsil at "
        "blur 0.5 px, tol 1e-3. The warm-start problem is left out (GeomLoss has no warm start).",
        "",
        "| problem | N | M | solver | dtype | seconds (wall) | CPU s | peak MiB | cost err | "
        "value err | grad cos | marg | ring | ref |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        head = f"| {r['problem']} | {r['n']} | {r['m']} | {r['solver']} |"
        if "note" in r:
            lines.append(f"{head} | {r['note']} | | | | | | | | {r['ref']} |")
            continue
        val = "" if math.isnan(r["value_rel"]) else f"{r['value_rel']:+.2%}"
        marg = "" if math.isnan(r["marg"]) else f"{r['marg']:.1e}"
        ring = "" if math.isnan(r["ring"]) or r["ring"] == 0 else f"{r['ring']:.0e}"
        lines.append(
            f"{head} {r['dtype']} | {r['seconds']:.3f} | {r['cpu']:.3f} | {r['peak_mib']:.0f} | "
            f"{r['cost_rel']:+.2%} | {val} | {r['cos']:.4f} | {marg} | {ring} | {r['ref']} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()

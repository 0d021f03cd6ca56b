"""Run one GeomLoss ``SamplesLoss`` solve; executed by ``bench_geomloss.py`` in the peer's venv.

Not part of otsil and never imported by it: it needs torch, geomloss and pykeops,
which live only in a separate virtualenv (see ``bench_geomloss.py``). Usage::

    VENV/bin/python _geomloss_worker.py PROBLEM.npz CONFIG_JSON OUT.npz

``PROBLEM.npz`` holds ``x, a, y, b`` in pixel units and ``res``; coordinates are
divided by ``res`` (a power of two, so exactly) to sit in the unit square, GeomLoss'
home ground. ``CONFIG_JSON`` gives ``backend``, ``blur`` (already in unit-square
units), ``scaling``, ``truncate``, ``cluster_scale`` (unit-square units or null),
``debias`` and ``dtype``. A small sub-problem is solved first, untimed, so that
KeOps' compilation (cached on disk) and torch's start-up are not counted.

``OUT.npz`` gets the loss value and the gradient of the loss w.r.t. the source
positions (unit-square units), wall and CPU seconds of the timed solve and the
process' peak RSS at its end; with ``debias=False`` also, computed after timing and
in pixel units, the transport cost of GeomLoss' plan rebuilt from its returned
potentials, that plan's target-marginal L1 error and the mass its window cut
(see :func:`plan_cost`; ``eps_px`` in the config is ε in pixel²).
"""

from __future__ import annotations

import json
import resource
import sys
import time
import warnings

import numpy as np


def peak_mib() -> float:
    """This process' peak RSS (VmHWM: per address space, so not inherited from the parent)."""
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def solve(x, a, y, b, cfg, dtype):
    """Loss value, gradient w.r.t. ``x`` and potentials (None when debiased)."""
    import torch
    from geomloss import SamplesLoss

    xt = torch.tensor(x, dtype=dtype, requires_grad=True)
    yt, at, bt = (torch.tensor(v, dtype=dtype) for v in (y, a, b))
    kw = dict(loss="sinkhorn", p=2, blur=cfg["blur"], scaling=cfg["scaling"])
    kw.update(debias=cfg["debias"], backend=cfg["backend"])
    if cfg["backend"] == "multiscale":
        kw.update(truncate=cfg.get("truncate", 5), cluster_scale=cfg.get("cluster_scale"))
    if cfg["debias"]:
        val = SamplesLoss(**kw)(at, xt, bt, yt)
        f = g = None
    else:
        # The potentials are what SamplesLoss sums into its value (<a, f> + <b, g>);
        # asking for them costs nothing extra and lets the caller rebuild the plan.
        f, g = SamplesLoss(potentials=True, **kw)(at, xt, bt, yt)
        val = (at * f).sum() + (bt * g).sum()
    (gx,) = torch.autograd.grad(val, [xt])
    pot = None if f is None else (f.detach().numpy(), g.detach().numpy())
    return float(val.detach()), gx.numpy(), pot


def plan_cost(x, a, y, b, g, eps, yhat, res, window=10):
    """⟨C, P⟩ and target-marginal L1 error of P_ij = a_i π_ij, π_ij ∝ b_j e^{(g_j − C_ij)/ε}.

    Dense when N·M ≤ 4e8; otherwise on the target pixels of a ±``window`` px window
    around ``yhat`` (targets are pixel centres); the third value is then the plan mass
    on the window's outer ring (0 for the dense computation), a bound-like indicator
    of what the window cut off.
    """
    from scipy.special import logsumexp

    n, m = len(x), len(y)
    cost, col, ring = 0.0, np.zeros(m), 0.0
    lb = np.log(b)
    if n * m <= 4e8:
        step = max(1, int(2e7 // m))
        for s in range(0, n, step):
            c = ((x[s : s + step, None, :] - y[None]) ** 2).sum(-1)
            z = lb + (g - c) / eps
            pi = np.exp(z - logsumexp(z, axis=1, keepdims=True))
            cost += float(a[s : s + step] @ (pi * c).sum(1))
            col += a[s : s + step] @ pi
        return cost, float(np.abs(col - b).sum()), 0.0
    idx = np.full((res, res), -1)
    ij = np.floor(y).astype(int)
    idx[ij[:, 1], ij[:, 0]] = np.arange(m)
    o = np.arange(-window, window + 1)
    ox, oy = (v.ravel() for v in np.meshgrid(o, o))
    edge = (np.abs(ox) == window) | (np.abs(oy) == window)
    step = 4000
    for s in range(0, n, step):
        cx = np.floor(yhat[s : s + step, 0]).astype(int)[:, None] + ox
        cy = np.floor(yhat[s : s + step, 1]).astype(int)[:, None] + oy
        inside = (cx >= 0) & (cx < res) & (cy >= 0) & (cy < res)
        j = np.where(inside, idx[np.clip(cy, 0, res - 1), np.clip(cx, 0, res - 1)], -1)
        valid = j >= 0
        jj = np.where(valid, j, 0)
        c = ((x[s : s + step, None, :] - y[jj]) ** 2).sum(-1)
        z = np.where(valid, lb[jj] + (g[jj] - c) / eps, -np.inf)
        pi = np.exp(z - logsumexp(z, axis=1, keepdims=True))
        w = a[s : s + step, None] * pi
        cost += float((w * c).sum())
        col += np.bincount(jj.ravel(), weights=w.ravel(), minlength=m)
        ring += float((w * edge).sum())
    return cost, float(np.abs(col - b).sum()), ring


def main():
    import torch

    src, cfg_json, out = sys.argv[1:4]
    cfg = json.loads(cfg_json)
    torch.set_num_threads(2)
    warnings.simplefilter("ignore")
    dtype = dict(float64=torch.float64, float32=torch.float32)[cfg["dtype"]]
    d = np.load(src)
    res = float(d["res"])
    x, y = d["x"] / res, d["y"] / res
    a, b = d["a"], d["b"]
    # Untimed warm-up on a sub-problem: same backend, dtype and options (compiles KeOps).
    k = min(len(x), len(y), 500)
    sub = slice(0, None, max(1, len(x) // k)), slice(0, None, max(1, len(y) // k))
    xs, ys = x[sub[0]], y[sub[1]]
    solve(xs, np.full(len(xs), 1 / len(xs)), ys, np.full(len(ys), 1 / len(ys)), cfg, dtype)

    c0, t0 = time.process_time(), time.perf_counter()
    val, grad, pot = solve(x, a, y, b, cfg, dtype)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = peak_mib()
    extra = {}
    if pot is not None:  # the plan's transport cost, in pixel units (untimed)
        px = d["x"]
        grad_px = grad * 2 * res
        g_px = pot[1].astype(float) * 2 * res**2
        yhat = px - grad_px / (2 * a[:, None])
        cost, marg, ring = plan_cost(px, a, d["y"], b, g_px, cfg["eps_px"], yhat, int(res))
        extra = dict(plan_cost=cost, marg=marg, ring=ring)
    np.savez(out, value=val, grad=grad, seconds=wall, cpu=cpu, peak_mib=peak, **extra)


if __name__ == "__main__":
    main()

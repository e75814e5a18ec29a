"""``swarm bench admm``: C-ADMM message rounds to 1e-3 of the central answer, and daqp vs osqp local solves.

For each N (jittered 0.2 m grid, 4x3 subgroup blocks, Sigma = diag(0.003, 0.004); targets ``groups``:
paper-like, every subgroup heads for its own task circle, or ``random``: one random target per robot, far
harder) a short sequence of control steps is built (for N >= 100 only a cold and one warm step, to fit the
time budget). Step 0 is solved from a cold start (copies / z from u_nom). Each later step moves the true
positions by dt * u* (the central answer) and draws fresh measurement noise (``noise_m``), and C-ADMM is
warm-started from the previous step's values and duals. Both variants run with
their spec rho (6.5 / 6.7) and default over-relaxation for a fixed budget, driven by
:func:`swarm_agents.core.admm_sync.run_sync`. A run counts the local iterations until max_i |u_i^(i) - u*_i| < 1e-3
and the message rounds that took: k for one-exchange, 2k - 1 for two-exchange. A second table runs the
streak stop (stop_streak = diameter + 2) at the smallest N and reports the rounds used and the error at the stop.

Local QP timing: the local QPs (matrices and the linear terms of real iterations) of up to 40 robots of
each N's first cold run are re-solved, in the same process and order, with both backends. Each solve is
timed with ``time.perf_counter`` (osqp warm-starts from the previous iterate of the same robot, daqp from
the previous active set) and the medians are reported.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import math
import time
from collections.abc import Sequence
from typing import Any

import networkx as nx
import numpy as np
from numpy.typing import NDArray

from swarm_agents.core import problem, tree
from swarm_agents.core.admm import DEFAULT_RELAXATION, AdmmAgent, AdmmWarm
from swarm_agents.core.admm_sync import SyncResult, run_sync
from swarm_agents.core.config import AdmmVariant, ControlConfig, MethodSpec
from swarm_agents.core.localqp import LocalQp
from swarm_agents.core.problem import RowSet
from swarm_agents.core.qp import CentralQp
from swarm_agents.runtime import benches

F = NDArray[np.float64]
VARIANTS: tuple[AdmmVariant, ...] = ("one-exchange", "two-exchange")
RHO: dict[AdmmVariant, float] = {"one-exchange": 0.25, "two-exchange": 0.5}
TARGET = 1e-3
GOAL_ROUNDS = 30


@dataclasses.dataclass(frozen=True)
class Layout:
    """Jittered grid: true positions x (N,2), covariance (N,2,2), targets (N,2), subgroups (N,)."""

    x: F
    cov: F
    targets: F
    groups: tuple[int, ...]


def grid_layout(n: int, seed: int, *, spacing_m: float = 0.2, jitter_m: float = 0.03,
                scenario: str = "random") -> Layout:
    """N robots on a jittered grid about 4:3 wide (8x6 at N = 48), row-major, 4x3 subgroup blocks.

    Targets: ``random`` - uniform over the swarm's area scaled to +-1.5 m at N = 48, independent per robot;
    ``groups`` - paper-like (8.1): each subgroup heads for a circle of radius 0.4 m placed 1.5 m (scaled)
    beyond its centroid, away from the swarm centre.
    """
    nx_ = max(1, round(math.sqrt(n * 4.0 / 3.0)))
    ny_ = math.ceil(n / nx_)
    rng = np.random.default_rng([seed, n])
    gx, gy = np.meshgrid(np.arange(nx_) * spacing_m, np.arange(ny_) * spacing_m)
    x = np.stack([gx.ravel(), gy.ravel()], axis=1)[:n]
    x = x - x.mean(axis=0) + rng.uniform(-jitter_m, jitter_m, x.shape)
    idx = np.arange(n)
    groups = (idx % nx_) // 4 + ((nx_ + 3) // 4) * ((idx // nx_) // 3)
    scale = max(1.0, spacing_m * nx_ / 1.6)
    if scenario == "random":
        targets = rng.uniform(-1.5, 1.5, (n, 2)) * scale
    elif scenario == "groups":
        targets = np.empty((n, 2))
        for g in np.unique(groups):
            members = np.flatnonzero(groups == g)
            c = x[members].mean(axis=0)
            away = c / max(float(np.linalg.norm(c)), 1e-9)
            phi = 2.0 * np.pi * np.arange(members.size) / members.size
            targets[members] = c + 1.5 * scale * away + 0.4 * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    else:
        raise ValueError(f"scenario: random or groups, got {scenario!r}")
    return Layout(x, np.tile(np.diag([0.003, 0.004]), (n, 1, 1)), targets, tuple(int(g) for g in groups))


def step_problem(cfg: ControlConfig, lay: Layout, x_hat: F) -> tuple[RowSet, F, int]:
    """Rows (6.1, LCT of 4.3), nominal controls and the coupling graph's diameter at measured positions."""
    n = x_hat.shape[0]
    spec = MethodSpec.for_method("central-lct", cfg)
    u_nom = problem.nominal_control(x_hat, lay.targets, cfg)
    edges = problem.candidate_edges(x_hat, cfg.r_comm_m, None)
    weights = problem.edge_weights(cfg, spec, edges, x_hat, lay.cov, u_nom)
    t = tree.lct(list(range(n)), weights, list(lay.groups))
    rows = problem.build_rows(cfg, spec, x_hat, lay.cov, edges, t.edges, u_nom=u_nom)
    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(zip(rows.pi.tolist(), rows.pj.tolist(), strict=True))
    diam = max(nx.diameter(g.subgraph(c)) for c in nx.connected_components(g))
    return rows, u_nom, int(diam)


def _to_target(res: SyncResult, u_star: F, variant: AdmmVariant) -> tuple[int | None, int | None]:
    err = np.abs(res.trajectory() - u_star[None]).max(axis=(1, 2))
    hit = np.flatnonzero(err < TARGET)
    if not hit.size:
        return None, None
    k = int(hit[0]) + 1
    return k, (k if variant == "one-exchange" else 2 * k - 1)


def _job(n: int, seq: int, variant: AdmmVariant, steps: int, seed: int, noise_m: float, max_iter: int,
         streak: bool, sample_qp: bool, scenario: str, rho: float) -> dict[str, Any]:
    """One chain of control steps for one variant; returns per-step measurements (and QP samples)."""
    base = ControlConfig()
    cfg = dataclasses.replace(base, admm_variant=variant, admm_rho=rho, admm_delta_mps=0.0,
                              admm_anchored=False)
    lay = grid_layout(n, seed * 1000 + seq, scenario=scenario)
    rng = np.random.default_rng([seed, seq, n, 7])
    x = lay.x.copy()
    warm: Sequence[AdmmWarm] | None = None
    out: dict[str, Any] = {"steps": [], "streak": [], "qp": []}
    samples: dict[int, tuple[LocalQp, list[F], int]] = {}

    def observer(rnd: int, agents: Sequence[AdmmAgent]) -> None:
        for a in agents[:40]:
            if a.finished:
                continue
            qp, fs, last = samples.get(a.rid, (a.local_qp, [], 0))
            if a.iteration != last and a.iteration <= 60 and qp is a.local_qp:
                fs.append(a.last_linear_term)
            samples[a.rid] = (qp, fs, a.iteration)

    for step in range(steps):
        x_hat = x + rng.normal(0.0, noise_m, x.shape) if (step and noise_m > 0) else x
        rows, u_nom, diam = step_problem(base, lay, x_hat)
        ref = CentralQp(base.alpha_mps, base.slack_weight).solve(rows, u_nom)
        obs = observer if (sample_qp and step == 0) else None
        res = run_sync(cfg, rows, u_nom, warm=warm, max_iter=max_iter, observer=obs)
        k, rounds = _to_target(res, ref.u, variant)
        out["steps"].append({"cold": step == 0, "k": k, "rounds": rounds, "qp": ref.status,
                             "pairs": len(set(zip(rows.pi.tolist(), rows.pj.tolist(), strict=True)))})
        if streak:
            s_res = run_sync(cfg, rows, u_nom, warm=warm, max_iter=max_iter, stop_streak=diam + 2)
            out["streak"].append({"cold": step == 0, "rounds": s_res.rounds, "diam": diam,
                                  "err": float(np.abs(s_res.u - ref.u).max()), "status": s_res.status})
        warm = res.warm()
        x = x + base.dt_s * ref.u
    out["qp"] = [(qp.data, fs) for qp, fs, _ in samples.values() if fs]
    return out


def _time_qps(samples: list[tuple[tuple[F, F, F, F, int], list[F]]]) -> dict[str, float]:
    t: dict[str, list[float]] = {"daqp": [], "osqp": []}
    diff = 0.0
    sizes: list[tuple[int, int]] = []
    for (h, A, lo, hi, ns), fs in samples:
        sizes.append((A.shape[1], A.shape[0]))
        xs: dict[str, list[F]] = {}
        for backend in ("daqp", "osqp"):
            qp = LocalQp(h, A, lo, hi, n_soft=ns, backend=backend, slack_weight=1e4)
            xs[backend] = []
            for f in fs:
                t0 = time.perf_counter()
                sol = qp.solve(f)
                t[backend].append(time.perf_counter() - t0)
                xs[backend].append(sol.x)
        diff = max([diff] + [float(np.abs(a - b).max()) for a, b in zip(xs["daqp"], xs["osqp"], strict=True)])
    return {"daqp_us": 1e6 * float(np.median(t["daqp"])), "osqp_us": 1e6 * float(np.median(t["osqp"])),
            "solves": float(len(t["daqp"])), "vars": float(np.median([s[0] for s in sizes])),
            "rows": float(np.median([s[1] for s in sizes])), "diff": diff}


def _fmt(vals: list[int | None]) -> str:
    got = [v for v in vals if v is not None]
    if not vals:
        return "-"
    miss = len(vals) - len(got)
    if not got:
        return f"none of {len(vals)}"
    txt = f"{float(np.median(got)):.0f} / {max(got)}"
    return txt + (f" ({miss} of {len(vals)} not reached)" if miss else "")


def bench_admm(sizes: tuple[int, ...] = (48, 200, 500), steps: int = 3, seed: int = 0, *,
               sequences: dict[int, int] | None = None, noise_m: float = 0.01, max_iter: int = 120,
               workers: int = 2, scenario: str = "groups", rho: dict[AdmmVariant, float] | None = None) -> str:
    """Run the benchmark and return a printable markdown report (see the module docstring).

    ``rho`` overrides the per-variant penalty (default: the spec values 0.25 / 0.5 of 6.7 / 6.5).
    """
    rhos = {**RHO, **(rho or {})}
    t_start = time.perf_counter()
    seqs = {48: 4, 200: 2, 500: 1} if sequences is None else sequences
    jobs: list[tuple[int, int, AdmmVariant, int]] = []
    for n in sizes:
        n_steps = steps if n < 100 else min(steps, 2)  # cold + one warm step at large N (time budget)
        for s in range(seqs.get(n, 1)):
            for v in VARIANTS:
                jobs.append((n, s, v, n_steps))
    smallest = min(sizes)
    with cf.ProcessPoolExecutor(max_workers=workers) as pool:
        futs = {job: pool.submit(_job, job[0], job[1], job[2], job[3], seed, noise_m, max_iter,
                                 job[0] == smallest, job[1] == 0 and job[2] == "one-exchange", scenario,
                                 rhos[job[2]])
                for job in sorted(jobs, key=lambda j: -j[0])}
        results = {job: f.result() for job, f in futs.items()}
    lines = [f"C-ADMM to max-norm {TARGET:g} of the central QP ({scenario} targets; fixed budget K = {max_iter}; "
             f"warm steps: positions "
             f"moved by dt u*, fresh noise {noise_m} m; rho one-exchange {rhos['one-exchange']}, two-exchange "
             f"{rhos['two-exchange']}; relaxation {DEFAULT_RELAXATION['one-exchange']} / "
             f"{DEFAULT_RELAXATION['two-exchange']})", "",
             "| N | pairs | variant | cold rounds med / max | cold iters med / max | warm rounds med / max "
             "| warm iters med / max | central slack steps |", "|---|---|---|---|---|---|---|---|"]
    summary: dict[tuple[int, AdmmVariant], list[int | None]] = {}
    for n in sizes:
        for v in VARIANTS:
            st = [s for job, r in results.items() if job[0] == n and job[2] == v for s in r["steps"]]
            cold, warm = [s for s in st if s["cold"]], [s for s in st if not s["cold"]]
            pairs = int(np.median([s["pairs"] for s in st]))
            summary[(n, v)] = [s["rounds"] for s in warm] or [s["rounds"] for s in cold]
            lines.append(f"| {n} | {pairs} | {v} | {_fmt([s['rounds'] for s in cold])} "
                         f"| {_fmt([s['k'] for s in cold])} "
                         f"| {_fmt([s['rounds'] for s in warm])} | {_fmt([s['k'] for s in warm])} "
                         f"| {sum(s['qp'] != 'optimal' for s in st)} of {len(st)} |")
    lines += ["", "Fewer message rounds to 1e-3 (median over warm steps):"]
    for n in sizes:
        med = {v: float(np.median([math.inf if r is None else r for r in summary[(n, v)]])) for v in VARIANTS}
        best = min(VARIANTS, key=lambda v: med[v])
        goal = "met" if med[best] <= GOAL_ROUNDS else "not met"
        shown = {v: (f"{med[v]:.0f}" if math.isfinite(med[v]) else f"> {max_iter * (1 if v == VARIANTS[0] else 2)}")
                 for v in VARIANTS}
        lines.append(f"- N = {n}: {best} ({shown['one-exchange']} vs {shown['two-exchange']} rounds); "
                     f"goal median <= {GOAL_ROUNDS} rounds: {goal}")
    lines += ["", f"Streak stop at N = {smallest} (stop_streak = diameter + 2, eps_abs/eps_rel from the config):",
              "", "| variant | start | rounds used med / max | max error vs central med / max | statuses |",
              "|---|---|---|---|---|"]
    for v in VARIANTS:
        st = [s for job, r in results.items() if job[0] == smallest and job[2] == v for s in r["streak"]]
        for is_cold in (True, False):
            sel = [s for s in st if s["cold"] == is_cold]
            if sel:
                errs = [s["err"] for s in sel]
                stat = ", ".join(sorted({s["status"] for s in sel}))
                lines.append(f"| {v} | {'cold' if is_cold else 'warm'} | {_fmt([s['rounds'] for s in sel])} | "
                             f"{np.median(errs):.1e} / {max(errs):.1e} | {stat} |")
    lines += ["", "Local QP solve time (same QPs, same process; one-exchange iterations 1-60 of up to 40 robots):", "",
              "| N | solves | vars | rows | daqp median us | osqp median us | osqp / daqp | max abs diff |",
              "|---|---|---|---|---|---|---|---|"]
    for n in sizes:
        samples = [smp for job, r in results.items() if job[0] == n for smp in r["qp"]]
        if samples:
            q = _time_qps(samples)
            lines.append(f"| {n} | {q['solves']:.0f} | {q['vars']:.0f} | {q['rows']:.0f} | {q['daqp_us']:.0f} | "
                         f"{q['osqp_us']:.0f} | {q['osqp_us'] / q['daqp_us']:.1f} | {q['diff']:.1e} |")
    lines += ["", f"bench wall time {time.perf_counter() - t_start:.0f} s ({workers} workers)"]
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``swarm bench admm [--quick]``, and ``--online``: the closed-loop budget sweep of :mod:`bench_online`."""
    p = benches.add_bench_parser(sub, "admm", __doc__, _command)
    benches.add_seeds(p)
    benches.add_quick(p)
    benches.add_workers(p)
    benches.add_steps(p)
    p.add_argument("--control", action="append", default=[], metavar="KEY=VALUE",
                   help="admm --online: override one [control] value of the dec-lct runs (VALUE is JSON), "
                   "repeatable; e.g. tree_overlap=false")
    p.add_argument("--online", action="store_true",
                   help="admm: closed-loop dec-lct per C-ADMM budget K against central-lct (bench_online.py): "
                   "perturbation ratio, rows violated, margins, lambda2, rounds per step")
    p.add_argument("--ks", default=None, metavar="K,K,...",
                   help="admm --online: the budgets (default 2,4,6,8,12,16,24,40)")
    benches.add_scenario(p)
    benches.add_out(p)


def _command(args: argparse.Namespace) -> int:
    if args.online:
        from swarm_agents.runtime import bench_online

        return bench_online.command(args)
    print(bench_admm(sizes=(48, 200) if args.quick else (48, 200, 500)))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m swarm_agents.runtime.bench_admm", description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[48, 200, 500])
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, default=0.01, help="fresh measurement noise std of warm steps, m")
    ap.add_argument("--max-iter", type=int, default=120)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scenario", choices=["random", "groups"], default="groups")
    ap.add_argument("--rho-one", type=float, default=RHO["one-exchange"])
    ap.add_argument("--rho-two", type=float, default=RHO["two-exchange"])
    a = ap.parse_args(argv)
    print(bench_admm(tuple(a.sizes), a.steps, a.seed, noise_m=a.noise, max_iter=a.max_iter, workers=a.workers,
                     scenario=a.scenario, rho={"one-exchange": a.rho_one, "two-exchange": a.rho_two}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

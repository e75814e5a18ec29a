"""``swarm bench core``: centralised step time (rows + tree + QP) at N = 48, 200, 1000, Monte Carlo pass time.

Instances are the paper48 layout grown to N robots (same spacing, four sector subgroups), measured with the
scenario's noise. Reports medians over repeated steps with the split into rows/weights, tree and QP, all
measured in the same run.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_server.scenario import group_of, initial_positions, load_scenario, targets
from swarm_agents.core import problem, tree
from swarm_agents.core.config import ControlConfig, MethodSpec
from swarm_agents.core.qp import CentralQp

from . import benches
from .setup import control_config


@dataclass(frozen=True)
class Instance:
    cfg: ControlConfig
    x_hat: NDArray[np.float64]
    cov: NDArray[np.float64]
    targets: NDArray[np.float64]
    groups: list[int]
    truth: NDArray[np.float64]


def instance(n: int, seed: int) -> Instance:
    """The paper48 layout grown to n robots, measured once with the scenario's noise."""
    sc = load_scenario("paper48").with_overrides(robots=n)
    cfg = control_config(sc)
    rng = np.random.default_rng(seed)
    x = initial_positions(sc)
    S = sc.noise.sensor_matrix
    x_hat = x + rng.multivariate_normal(np.zeros(2), S, size=n)
    cov = np.tile(S, (n, 1, 1))
    return Instance(cfg, x_hat, cov, targets(sc, 0), [int(g) for g in group_of(sc)], x)


def bench_core(sizes: tuple[int, ...] = (48, 200, 1000), repeats: int = 7, quick: bool = False) -> str:
    if quick:
        sizes, repeats = (48, 200), 3
    lines = ["| N | pairs | rows+weights ms | tree ms | QP ms | step total ms | QP status |",
             "|---|---|---|---|---|---|---|"]
    for n in sizes:
        inst = instance(n, 0)
        cfg, x_hat, cov, tgt, groups = inst.cfg, inst.x_hat, inst.cov, inst.targets, inst.groups
        spec = MethodSpec.for_method("central-lct", cfg)
        qp = CentralQp(cfg.alpha_mps)
        t_rows, t_tree, t_qp = [], [], []
        status = ""
        n_pairs = 0
        for _ in range(repeats):
            t0 = time.perf_counter()
            u_nom = problem.nominal_control(x_hat, tgt, cfg)
            edges = problem.candidate_edges(x_hat, cfg.r_comm_m, None)
            w = problem.edge_weights(cfg, spec, edges, x_hat, cov, u_nom)
            t1 = time.perf_counter()
            tr = tree.lct(range(n), w, groups)
            t2 = time.perf_counter()
            rows = problem.build_rows(cfg, spec, x_hat, cov, edges, tr.edges, u_nom=u_nom)
            res = qp.solve(rows, u_nom)
            t3 = time.perf_counter()
            t_rows.append(t1 - t0)
            t_tree.append(t2 - t1)
            t_qp.append(t3 - t2)
            status = res.status
            n_pairs = len(edges)
        med = [float(np.median(v)) * 1e3 for v in (t_rows, t_tree, t_qp)]
        lines.append(f"| {n} | {n_pairs} | {med[0]:.2f} | {med[1]:.2f} | {med[2]:.2f} | {sum(med):.2f} | {status} |")
    lines.append("")
    lines.append(_mc_pass())
    return "\n".join(lines)


def _mc_pass(samples: int = 100_000, repeats: int = 5) -> str:
    """Time of one Monte Carlo pass (1e5 posterior samples of a C-BOX pair at a boundary control)."""
    rng = np.random.default_rng(0)
    S = np.diag([0.003, 0.004])[None]
    xi, xj = np.array([[0.3, 0.2]]), np.zeros((1, 2))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        L = np.linalg.cholesky(S[0])
        ei = rng.standard_normal((samples, 2)) @ L.T
        ej = rng.standard_normal((samples, 2)) @ L.T
        x = (xi - ei) - (xj - ej)
        du = np.array([0.1, -0.05])
        g = -2.0 * x @ du + 2.0 * (0.36 - np.einsum("ij,ij->i", x, x))
        _ = float(np.mean(g >= 0))
        times.append(time.perf_counter() - t0)
    return f"Monte Carlo pass (1e5 samples, one C-BOX pair): median {np.median(times) * 1e3:.2f} ms"


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``swarm bench core [--quick]``."""
    benches.add_quick_bench(sub, "core", __doc__, lambda quick: bench_core(quick=quick))


if __name__ == "__main__":
    print(bench_core())

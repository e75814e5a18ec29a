"""Pure helpers of the process runtime: robot id lists, packing, endpoints and child arguments."""

from __future__ import annotations

import pytest

from swarm_agents.cli import build_parser, main
from swarm_agents.cli.options import payload_fault_plan
from swarm_agents.cli.roles import _experiment
from swarm_agents.runtime.launcher import (
    LaunchOptions,
    auto_agents_per_process,
    chunks,
    experiment_argv,
    fault_plan_argv,
)
from swarm_agents.runtime.node import NetOptions, format_ids, parse_ids
from swarm_agents.runtime.run import RunError, RunOptions
from transport.fault import FaultPlan, Partition


@pytest.mark.parametrize(("text", "ids"), [("3", (3,)), ("0-3", (0, 1, 2, 3)), ("5,1,1", (1, 5)),
                                           ("0-2,7,9-10", (0, 1, 2, 7, 9, 10))])
def test_parse_ids_reads_ranges_and_lists_and_format_ids_inverts_it(text: str, ids: tuple[int, ...]) -> None:
    assert parse_ids(text) == ids
    assert parse_ids(format_ids(ids)) == ids


@pytest.mark.parametrize("text", ["", "a", "3-1", "-1", "1-", "1,,2"])
def test_parse_ids_rejects_bad_syntax(text: str) -> None:
    with pytest.raises(RunError):
        parse_ids(text)


def test_parse_ids_names_robots_the_scenario_lacks() -> None:
    with pytest.raises(RunError, match=r"\[8, 9\]"):
        parse_ids("6-9", n_robots=8)


@pytest.mark.parametrize(("n", "per"), [(48, 1), (48, 12), (8, 3), (5, 10)])
def test_chunks_cover_every_robot_once_in_order(n: int, per: int) -> None:
    groups = chunks(n, per)
    assert [i for g in groups for i in g] == list(range(n))
    assert all(1 <= len(g) <= per for g in groups)


@pytest.mark.parametrize(("n", "cores", "per"), [(48, 2, 12), (48, 16, 3), (8, 2, 2), (3, 2, 1)])
def test_default_packing_is_max_of_4_and_the_cores_processes(n: int, cores: int, per: int) -> None:
    assert auto_agents_per_process(n, cores) == per


@pytest.mark.parametrize("kwargs", [{"mode": "router"}, {"mode": "client"}, {"listen": ("127.0.0.1:7447",)},
                                    {"connect_wait_s": 0.0}])
def test_net_options_reject_what_cannot_work(kwargs: dict[str, object]) -> None:
    with pytest.raises(RunError):
        NetOptions(**kwargs)  # type: ignore[arg-type]


def test_net_options_round_trip_to_role_arguments() -> None:
    net = NetOptions(mode="client", connect=("tcp/10.0.0.1:7447",), listen=("tcp/0.0.0.0:7448",), lease_ms=2000)
    argv = net.argv()
    assert argv[argv.index("--mode") + 1] == "client" and argv[argv.index("--connect") + 1] == "tcp/10.0.0.1:7447"
    settings = net.settings()
    assert settings.shared_memory is False and settings.connect_timeout_ms == -1


@pytest.mark.parametrize("kwargs", [{"topology": "mesh"}, {"agents_per_process": 0}, {"namespace": "a//b"},
                                    {"listen": ("localhost:7447",)}, {"wait_agents_s": 0.0}])
def test_launch_options_reject_bad_values(kwargs: dict[str, object]) -> None:
    with pytest.raises(RunError):
        LaunchOptions(**kwargs)  # type: ignore[arg-type]


def test_experiment_arguments_carry_every_option_the_roles_must_agree_on() -> None:
    opts = RunOptions(scenario="small8", method="dec-lct", robots=6, steps=7, seed=3, estimator="kalman", sigma=0.8,
                      cov_scale=2.0, round_timeout_ms=1234.0, control_overrides=(("rho", 0.2),))
    argv = experiment_argv(opts)
    pairs = dict(zip(argv[::2], argv[1::2], strict=True))
    assert pairs == {"--scenario": "small8", "--method": "dec-lct", "--seed": "3", "--round-timeout-ms": "1234.0",
                     "--robots": "6", "--steps": "7", "--estimator": "kalman", "--sigma": "0.8",
                     "--cov-scale": "2.0", "--control": "rho=0.2"}


EVERY_FIELD = FaultPlan(drop=0.15, delay_ms=12.5, jitter_ms=3.0, duplicate=0.2, reorder=0.1, reorder_ms=4.0,
                        partitions=(Partition.parse("0,1|2,3@1-4"), Partition.parse("4|5@2-")))


@pytest.mark.parametrize("role", [["sim"], ["agent", "--ids", "0-2"], ["planner"]])
@pytest.mark.parametrize("plan", [EVERY_FIELD, FaultPlan()], ids=["every-field", "none"])
def test_every_role_builds_exactly_the_launchers_fault_plan(role: list[str], plan: FaultPlan) -> None:
    """The launcher hands the plan over as one payload; the child's RunOptions carry an equal plan (reorder and
    reorder_ms included, which no user option sets), whatever the role."""
    opts = RunOptions(scenario="small8", robots=6, steps=5, faults=plan)
    args = build_parser().parse_args([*role, *experiment_argv(opts), *fault_plan_argv(opts.faults)])
    assert payload_fault_plan(args) == plan
    assert _experiment(args).faults == plan and _experiment(args).robots == 6


def test_an_agent_without_a_payload_takes_its_fault_options() -> None:
    args = build_parser().parse_args(["agent", "--id", "0", "--drop", "0.25", "--partition", "0|1@2-3"])
    assert payload_fault_plan(args) == FaultPlan(drop=0.25, partitions=(Partition.parse("0|1@2-3"),))
    assert payload_fault_plan(build_parser().parse_args(["sim"])) == FaultPlan()


@pytest.mark.parametrize(("argv", "match"), [
    (["agent", "--ids", "0-2", "--fault-plan", "{drop"], "--fault-plan: not JSON"),
    (["agent", "--ids", "0-2", "--fault-plan", '{"drop": 0.1}'], "--fault-plan: missing entries"),
    (["agent", "--ids", "0-2", "--fault-plan", FaultPlan().to_json(), "--drop", "0.1"], "leave out --drop"),
    (["sim", "--fault-plan", "[]"], "--fault-plan: expected a JSON object"),
    (["planner", "--fault-plan", FaultPlan().to_json().replace("0.0", "-1.0", 1)], "--fault-plan: drop"),
    (["sim", "--run-info", "{"], "--run-info: not JSON"),
    (["sim", "--run-info", "[1]"], "--run-info: expected a JSON object"),
])
def test_a_bad_payload_is_a_one_line_error_and_exit_2(argv: list[str], match: str,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*argv, "--scenario", "small8"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith(f"swarm {argv[0]}: error: ") and match in err

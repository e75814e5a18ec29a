"""Key builders produce the keys of docs/wire.md, "Keys"; ``matches`` agrees with Zenoh's own
key-expression intersection; parsing and namespaces."""

from __future__ import annotations

import random
import re

import pytest
import zenoh
from hypothesis import given
from hypothesis import strategies as st

from transport import keyexpr as kx

NS = "swarm/run-0000abcd"


def test_builders_spell_the_documented_keys() -> None:
    assert kx.obs(NS, 3) == "swarm/run-0000abcd/sim/obs/3"
    assert kx.radio(NS) == "swarm/run-0000abcd/sim/radio"
    assert kx.beacon(NS, 12) == "swarm/run-0000abcd/agent/12/beacon"
    assert kx.tree(NS, 0) == "swarm/run-0000abcd/agent/0/tree"
    assert kx.admm(NS, 7) == "swarm/run-0000abcd/agent/7/admm"
    assert kx.cmd(NS, 7) == "swarm/run-0000abcd/agent/7/cmd"
    assert kx.telemetry_step(NS) == "swarm/run-0000abcd/telemetry/step"
    assert kx.telemetry_agent(NS, 5) == "swarm/run-0000abcd/telemetry/agent/5"
    assert kx.alive(NS, 5) == "swarm/run-0000abcd/alive/5"
    assert kx.ctl(NS, "faults") == "swarm/run-0000abcd/ctl/faults"
    assert kx.ctl(NS, "run/start") == "swarm/run-0000abcd/ctl/run/start"


def test_wildcards_spell_the_documented_expressions() -> None:
    assert kx.all_cmds(NS) == "swarm/run-0000abcd/agent/*/cmd"
    assert kx.all_beacons(NS) == "swarm/run-0000abcd/agent/*/beacon"
    assert kx.all_trees(NS) == "swarm/run-0000abcd/agent/*/tree"
    assert kx.all_admm(NS) == "swarm/run-0000abcd/agent/*/admm"
    assert kx.all_obs(NS) == "swarm/run-0000abcd/sim/obs/*"
    assert kx.all_alive(NS) == "swarm/run-0000abcd/alive/*"
    assert kx.all_agent_telemetry(NS) == "swarm/run-0000abcd/telemetry/agent/*"
    assert kx.all_telemetry(NS) == "swarm/run-0000abcd/telemetry/**"
    assert kx.all_ctl(NS) == "swarm/run-0000abcd/ctl/**"
    assert kx.all_agents(NS) == "swarm/run-0000abcd/agent/**"
    assert kx.everything(NS) == "swarm/run-0000abcd/**"


@pytest.mark.parametrize("ns", ["", "a//b", "/a", "a/", "a*", "a/**", "a b", "a/$x", "ä", "a.b"])
def test_bad_namespaces_are_rejected(ns: str) -> None:
    with pytest.raises(ValueError):
        kx.validate_namespace(ns)
    with pytest.raises(ValueError):
        kx.beacon(ns, 1)


@pytest.mark.parametrize("rid", [-1, True, 1.0, "3"])
def test_bad_robot_ids_are_rejected(rid: object) -> None:
    with pytest.raises(ValueError):
        kx.beacon(NS, rid)  # type: ignore[arg-type]


@pytest.mark.parametrize("what", ["", "a//b", "*", "a/**", "a b"])
def test_bad_ctl_names_are_rejected(what: str) -> None:
    with pytest.raises(ValueError):
        kx.ctl(NS, what)


@pytest.mark.parametrize(
    ("build", "kind"),
    [
        (kx.obs, "obs"),
        (kx.beacon, "beacon"),
        (kx.tree, "tree"),
        (kx.admm, "admm"),
        (kx.cmd, "cmd"),
        (kx.telemetry_agent, "telemetry_agent"),
        (kx.alive, "alive"),
    ],
)
@pytest.mark.parametrize("rid", [0, 1, 47, 10**12])
def test_parse_rid_inverts_every_builder(build: object, kind: kx.Kind, rid: int) -> None:
    key = build(NS, rid)  # type: ignore[operator]
    assert kx.parse_rid(key, kind) == rid
    assert kx.parse_rid(key, "tree" if kind != "tree" else "admm") is None


@pytest.mark.parametrize(
    "key",
    [
        "swarm/agent/01/admm",
        "swarm/agent/-1/admm",
        "swarm/agent/x/admm",
        "agent/1/admm",
        "swarm/agent/1/admm/extra",
        "swarm/agents/1/admm",
        "sw rm/agent/1/admm",
        "swarm/agent/1/tree",
    ],
)
def test_parse_rid_rejects_other_keys(key: str) -> None:
    assert kx.parse_rid(key, "admm") is None


def test_sender_and_peer_traffic_classification() -> None:
    assert kx.sender_rid(kx.beacon(NS, 4)) == 4
    assert kx.sender_rid(kx.cmd(NS, 4)) == 4
    assert kx.sender_rid(kx.telemetry_agent(NS, 4)) == 4
    assert kx.sender_rid(kx.obs(NS, 4)) is None
    assert kx.sender_rid(kx.telemetry_step(NS)) is None
    assert all(kx.is_agent_to_agent(f(NS, 2)) for f in (kx.beacon, kx.tree, kx.admm))
    assert not any(kx.is_agent_to_agent(f(NS, 2)) for f in (kx.cmd, kx.obs, kx.alive))
    assert not kx.is_agent_to_agent(kx.radio(NS))
    assert not kx.is_agent_to_agent(kx.telemetry_step(NS))


def test_validate_keyexpr_and_concreteness() -> None:
    assert kx.validate_keyexpr("a/*/b/**") == "a/*/b/**"
    assert kx.is_concrete("a/b.c/d-e_f") and not kx.is_concrete("a/*") and not kx.is_concrete("**")
    for bad in ("", "a//b", "/a", "a/", "a/**/**", "a*", "a/$*", "a/@b", "a b", "a/#", "a?b"):
        with pytest.raises(ValueError):
            kx.validate_keyexpr(bad)
    with pytest.raises(ValueError):
        kx.validate_key("a/*")


@pytest.mark.parametrize(
    ("keyexpr", "key", "expected"),
    [
        ("a/*/c", "a/b/c", True),
        ("a/*/c", "a/c", False),
        ("a/*/c", "a/b/b/c", False),
        ("a/**/c", "a/c", True),
        ("a/**/c", "a/b/b/c", True),
        ("a/**", "a", True),
        ("**", "x/y/z", True),
        ("*", "x/y", False),
        ("a/b", "a/b", True),
        ("a/b", "a/bb", False),
        ("**/b/*", "b/c", True),
        ("**/b/*", "a/b", False),
    ],
)
def test_matches_examples(keyexpr: str, key: str, expected: bool) -> None:
    assert kx.matches(keyexpr, key) is expected
    assert zenoh.KeyExpr.autocanonize(keyexpr).intersects(key) is expected


_pattern = st.lists(st.sampled_from(["a", "b", "*", "**"]), min_size=1, max_size=6).map("/".join)
_key = st.lists(st.sampled_from(["a", "b", "ab"]), min_size=1, max_size=6).map("/".join)


@given(_pattern, _key)
def test_matches_agrees_with_zenoh_intersects(keyexpr: str, key: str) -> None:
    reference = zenoh.KeyExpr.autocanonize(keyexpr).intersects(zenoh.KeyExpr(key))
    assert kx.matches(keyexpr, key) is reference


def test_fresh_namespace_is_valid_and_reproducible_with_an_rng() -> None:
    ns = kx.fresh_namespace()
    assert re.fullmatch(r"swarm/run-[0-9a-f]{8}", ns) and kx.validate_namespace(ns) == ns
    assert kx.fresh_namespace(random.Random(3)) == kx.fresh_namespace(random.Random(3))
    assert kx.fresh_namespace(random.Random(3)) != kx.fresh_namespace(random.Random(4))
    assert kx.fresh_namespace(random.Random(3), prefix="lab/a").startswith("lab/a/run-")
    with pytest.raises(ValueError):
        kx.fresh_namespace(prefix="bad prefix")

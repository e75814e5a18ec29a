"""Dec-LCT tree agreement: flooding of node records plus local lexicographic Kruskal (docs/algorithms.md,
"Dec-LCT tree agreement").

Theory of operation. Every robot starts a control step knowing its own *node record*: its id, its
subgroup, the neighbours it heard this step (measured distance <= R_c) and the edge weight w_ij of each
(computed in canonical order, so both endpoints hold bit-identical weights). Robots flood records: in each
round a robot broadcasts the records that some neighbour still lacks, and the ids of the records it took since
its previous message (``have``); a record goes out again until the neighbour is known to hold it, so a lost
message is repaired by a later round's retransmission. A neighbour's answer to our message of round r is its
message of round r + 1, so a record sent to it in round r is not sent again in round r + 1: without loss every
robot sends each record once. An edge exists
iff both endpoints list each other. A robot's knowledge is *closed* when every node named in a record it
holds has its record too: it then holds its whole connected component, which takes eccentricity rounds, at
most the graph diameter. It then runs :func:`tree.lct` on its *component* (the robots it reaches over edges,
i.e. mutual listings), exactly as the central planner does, so every robot of a component ends with the
identical tree (the key is unique). If the component is not the whole live swarm the status says so
(``graph_disconnected``); if a subgroup is split inside it, the previous tree stays enforced (4.3).

Component trees (our addition to 4.3, for message loss). A component smaller than the live swarm is what a
robot sees when beacons are lost (an edge needs both endpoints to have heard each other), far more often than
a truly split graph: at 30 % loss on paper48 some robot is missing from every view at nearly every step. Keeping
the whole previous tree there freezes it, and at step 0 (no previous tree) enforces nothing at all, for the
whole run. So a robot whose component has a valid LCT adopts that tree's incident edges and keeps its previous
tree edges to robots outside the component. Over all robots that enforces every component's LCT plus the
previous tree's edges between components: if the previous tree spanned the swarm (and each subgroup), so does
the result (contract each component: the previous tree connects the contracted graph); at step 0 it is a
spanning forest, one tree per component.

Edge-membership handshake (5, rules 1-3): a robot's final message carries the tree edges it adopted. An
incident edge to a robot of its component is enforced iff (it is in the new tree and both endpoints adopted
it) or (it was in the previous tree and not both endpoints completed the protocol); an incident previous
edge to a robot outside the component stays. Both endpoints evaluate this rule on the same data and so agree.
Kept out: transport, timing (the shell decides when a round is over).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from .tree import Edge, TreeResult, TreeStatus, canonical, choose_tree, eligible, lct


@dataclass(frozen=True)
class NodeRecord:
    """One robot's adjacency for this step: neighbours heard and the weight of each edge (same order)."""

    node: int
    group: int
    nbrs: tuple[int, ...]
    weights: tuple[float, ...]


@dataclass(frozen=True)
class TreeRound:
    """What a robot broadcasts in one protocol round."""

    sender: int
    round: int
    records: tuple[NodeRecord, ...]
    have: tuple[int, ...]
    complete: bool
    adopted: tuple[Edge, ...]


@dataclass
class TreeProtocol:
    """One robot's flooding state for one control step."""

    rid: int
    own: NodeRecord
    live: frozenset[int]
    previous: tuple[Edge, ...] = ()
    records: dict[int, NodeRecord] = field(default_factory=dict)
    neighbour_have: dict[int, set[int]] = field(default_factory=dict)
    """What each neighbour is known to hold: the union of its ``have`` announcements, the records it sent us and
    its own id (only ever grows; a lost announcement leaves it short, which re-sends records, never loses one)."""
    neighbour_complete: dict[int, bool] = field(default_factory=dict)
    neighbour_adopted: dict[int, frozenset[Edge]] = field(default_factory=dict)
    round: int = 0
    result: TreeResult | None = None
    adopted: tuple[Edge, ...] = ()
    component: frozenset[int] = frozenset()
    """Once complete: the robots this one reaches over edges of its view (itself included)."""
    component_ok: bool = False
    """Once complete: the component's LCT is valid (it spans the component and each subgroup in it)."""
    sent_complete: bool = False
    records_sent: int = 0

    _unresolved: set[int] = field(default_factory=set, repr=False)
    """Nodes named in a held record whose own record is not held yet: the view is closed when it is empty."""
    _lacks: dict[int, set[int]] = field(default_factory=dict, repr=False)
    """Per graph neighbour, the held records it is not known to hold (what :meth:`outgoing` sends it)."""
    _fresh: list[int] = field(default_factory=list, repr=False)
    """Records taken since our previous message: the next message's ``have``."""
    _in_flight: dict[int, set[int]] = field(default_factory=dict, repr=False)
    """Per neighbour, the records our message of the previous round sent it: its answer to that message is this
    round's, so they are not sent again until that answer has come (or failed to come) without them."""

    def __post_init__(self) -> None:
        # Incremental bookkeeping keeps a round's work proportional to what changed in it (new records, new
        # announcements), not to the size of the view: at N = 1000 a view holds a thousand records.
        self._lacks = {nb: set() for nb in self.own.nbrs}
        self._take([self.own])

    def _take(self, recs: Sequence[NodeRecord]) -> None:
        """Hold ``recs`` (records not held yet, distinct nodes): they are fresh, and every neighbour not known to
        hold one lacks it. Set operations over the batch: a round's records are taken in C, not one by one."""
        if not recs:
            return
        ids = {rec.node for rec in recs}
        self.records.update((rec.node, rec) for rec in recs)
        self._fresh.extend(ids)
        named = set().union(*(rec.nbrs for rec in recs))
        self._unresolved -= ids
        self._unresolved |= named.difference(self.records)
        for nb, lacking in self._lacks.items():
            lacking |= ids.difference(self.neighbour_have.get(nb, ()))

    def _holds(self, nb: int, nodes: set[int]) -> None:
        """Neighbour ``nb`` is known to hold ``nodes``."""
        self.neighbour_have.setdefault(nb, set()).update(nodes)
        lacking = self._lacks.get(nb)
        if lacking is not None:
            lacking -= nodes

    @property
    def neighbours(self) -> tuple[int, ...]:
        return self.own.nbrs

    @property
    def complete(self) -> bool:
        return self.result is not None

    def _closed(self) -> bool:
        return not self._unresolved

    def _view(self) -> tuple[NodeRecord, ...]:
        """The known records in id order: what the tree and the diameter are functions of."""
        return tuple(self.records[n] for n in sorted(self.records))

    def _finish(self) -> None:
        comp = _component_of(self._view(), self.rid)
        res = _lct_of(comp)
        self.component = frozenset(r.node for r in comp)
        self.component_ok = res.status == "ok"
        if not self.live <= self.component:
            res = TreeResult(res.edges, "graph_disconnected")
        self.result = res
        if self.component_ok:
            self.adopted = tuple(e for e in res.edges if self.rid in e)

    def outgoing(self) -> TreeRound:
        """The message of the current round: records some neighbour may lack, what we have, our status."""
        if not self.complete and self._closed():
            self._finish()
        open_nbs = [nb for nb in self._lacks if not self.neighbour_complete.get(nb, False)]
        wanted: set[int] = set()
        for nb in open_nbs:
            wanted |= self._lacks[nb].difference(self._in_flight.get(nb, ()))
        self._in_flight = {nb: self._lacks[nb] & wanted for nb in open_nbs}
        missing = [self.records[node] for node in sorted(wanted)]
        have, self._fresh = tuple(sorted(self._fresh)), []
        msg = TreeRound(self.rid, self.round, tuple(missing), have, self.complete, self.adopted)
        self.sent_complete = self.complete
        self.records_sent += len(missing)
        return msg

    def on_round(self, received: Mapping[int, TreeRound]) -> None:
        """Absorb the neighbours' messages of the current round (missing senders are simply absent).

        Only graph neighbours count: a robot in radio range but beyond R_c (by the measured positions) is
        not an edge, and its records would let another component's nodes into this robot's view, which then
        never closes (the flooding forwards records along graph edges only)."""
        nbrs = self.own.nbrs
        senders = [sender for sender in sorted(received) if sender in nbrs]
        new: dict[int, NodeRecord] = {}
        for sender in senders:  # the first copy of a record in id order of the senders is the one held
            for rec in received[sender].records:
                if rec.node not in self.records and rec.node not in new:
                    new[rec.node] = rec
        self._take(list(new.values()))
        for sender in senders:
            msg = received[sender]
            self._holds(sender, {sender, *msg.have, *(rec.node for rec in msg.records)})
            if msg.complete:
                self.neighbour_complete[sender] = True
                self.neighbour_adopted[sender] = frozenset(msg.adopted)
        self.round += 1
        if not self.complete and self._closed():
            self._finish()

    def waiting_for(self) -> tuple[int, ...]:
        """Neighbours whose message of this round is still needed: those that have not completed, and, while this
        robot's own view is not closed, every neighbour (the records it lacks come from them; a complete
        neighbour is not done, so it sends, while this robot is incomplete)."""
        if not self.complete:
            return self.neighbours
        return tuple(nb for nb in self.neighbours if not self.neighbour_complete.get(nb, False))

    @property
    def done(self) -> bool:
        """Complete, our complete message sent, and every neighbour complete: nothing more to exchange."""
        return self.complete and self.sent_complete and not self.waiting_for()

    def enforced(self, heard: Iterable[int] = ()) -> tuple[Edge, ...]:
        """Incident edges to enforce this step (handshake rule of 5). Call when done or out of budget.

        ``heard``: robots whose beacon arrived this step. A previous tree edge to a heard robot that is no
        longer a graph neighbour (measured distance > R_c) stays enforced while the new tree is not agreed
        (4.3 fallback, 9a: its connectivity rows only); it is dropped once this robot holds a valid tree of
        a component that robot belongs to. A previous edge to a robot outside that component stays (see the
        module docstring: component trees).
        """
        prev = {e for e in self.previous if self.rid in e}
        new = set(self.adopted)
        ok = self.component_ok
        nbrs = set(self.neighbours)
        out: set[Edge] = set()
        # previous edges this step's tree cannot replace: every one while no valid tree is held, else those
        # leaving the component (beyond R_c by the measurements, or heard one-way)
        outside = (set(heard) | nbrs) - self.component if ok else set(heard) - nbrs
        out.update(e for j in outside if (e := canonical(self.rid, j)) in prev)
        for nb in self.neighbours:
            if ok and nb not in self.component:
                continue
            e = canonical(self.rid, nb)
            both_complete = ok and self.neighbour_complete.get(nb, False)
            partner_new = self.neighbour_adopted.get(nb, frozenset())
            if (e in new and e in partner_new) or (e in prev and not both_complete):
                out.add(e)
        return tuple(sorted(out))

    def tree_status(self) -> TreeStatus:
        return "graph_disconnected" if self.result is None else self.result.status

    def full_tree(self) -> tuple[Edge, ...]:
        """The whole agreed tree as this robot computed it (for telemetry); previous tree on fallback."""
        if self.result is None:
            return self.previous
        edges, _ = choose_tree(self.result, self.previous or None)
        return edges

    def diameter(self) -> int:
        """Hop diameter of the known component (every robot of it computes the same value)."""
        return _diameter_of(self._view())


# Every robot of a component computes the tree and the diameter from the same records; the robots one process
# hosts share these caches, so the work is done once per process and step (pure functions of the records).
@functools.lru_cache(maxsize=64)
def _lct_of(view: tuple[NodeRecord, ...]) -> TreeResult:
    records = {r.node: r for r in view}
    weights: dict[Edge, float] = {}
    for rec in view:
        for nb, w in zip(rec.nbrs, rec.weights, strict=True):
            other = records.get(nb)
            if other is not None and rec.node in other.nbrs and rec.node < nb:
                weights[(rec.node, nb)] = w
    return lct([r.node for r in view], weights, _GroupLookup({r.node: r.group for r in view}))


@functools.lru_cache(maxsize=64)
def _component_of(view: tuple[NodeRecord, ...], rid: int) -> tuple[NodeRecord, ...]:
    """The records of the robots ``rid`` reaches over edges of ``view`` (an edge: both list each other) that the
    tree may use (weight < +inf: not blocked from sight, docs/algorithms.md "Line of sight"), in id order. A
    record heard one way only (its robot lists a neighbour that does not list it back) is in the view but not in
    the component; so is a robot reached only over ineligible edges (the flooding still crosses them: the two
    robots hear each other), exactly as ``tree.component_trees`` splits the graph centrally."""
    records = {r.node: r for r in view}
    seen = {rid}
    stack = [rid]
    while stack:
        rec = records[stack.pop()]
        for nb, w in zip(rec.nbrs, rec.weights, strict=True):
            other = records.get(nb)
            if nb not in seen and other is not None and rec.node in other.nbrs and eligible(w):
                seen.add(nb)
                stack.append(nb)
    return tuple(records[n] for n in sorted(seen))


@functools.lru_cache(maxsize=64)
def _diameter_of(view: tuple[NodeRecord, ...]) -> int:
    if len(view) < 2:
        return 0
    records = {r.node: r for r in view}
    index = {r.node: k for k, r in enumerate(view)}
    rows, cols = [], []
    for rec in view:
        for nb in rec.nbrs:
            other = records.get(nb)
            if other is not None and rec.node in other.nbrs:
                rows.append(index[rec.node])
                cols.append(index[nb])
    g = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(view), len(view)))
    d = shortest_path(g, unweighted=True, directed=False)
    finite = d[np.isfinite(d)]
    return int(finite.max()) if finite.size else 0


class _GroupLookup(Sequence[int]):
    """Adapter so :func:`lct` can index a sparse id -> group mapping."""

    def __init__(self, groups: Mapping[int, int]) -> None:
        self._g = dict(groups)

    def __getitem__(self, i: int) -> int:  # type: ignore[override]
        return self._g[i]

    def __len__(self) -> int:
        return len(self._g)


def flood_sync(records: Iterable[NodeRecord], live: Iterable[int], previous: tuple[Edge, ...] = (),
               budget: int = 200, drop: object = None,
               radio: Mapping[int, Iterable[int]] | None = None) -> dict[int, TreeProtocol]:
    """Run the protocol for every robot with synchronous rounds (tests and benchmarks).

    ``drop``: optional callable (sender, receiver, round) -> bool that loses a message. ``radio``: who hears
    whom (robot -> robots in radio range, a superset of the graph neighbours), as in the runtime, where a
    broadcast reaches every robot in radio range; default: the graph neighbours.
    """
    live_set = frozenset(live)
    protos = {r.node: TreeProtocol(r.node, r, live_set, previous) for r in records}
    for _ in range(budget):
        if all(p.done for p in protos.values()):
            break
        out = {rid: p.outgoing() for rid, p in protos.items() if not p.done}
        for rid, p in protos.items():
            if p.done:
                continue
            hears = p.neighbours if radio is None else radio[rid]
            got = {nb: out[nb] for nb in hears if nb in out
                   and not (callable(drop) and drop(nb, rid, p.round))}
            p.on_round(got)
    return protos

"""The two C-ADMM variants: what one iteration computes and sends (docs/algorithms.md, "C-ADMM"; section numbers:
"Section numbers in the code").

Both keep y_i = (u_i^(i), {u_v^(i)}) and solve the same local QP (:class:`~admm.AdmmAgent`, which holds
everything they share: partners, the QP, the half split, the ledger, stopping and the answer). They differ in
the duals, the linear term of the QP, the packets and the dual update:

* :class:`OneExchange` (6.7, the default): solve -> ONE packet (own value, copies, copy duals) -> local dual
  update -> solve. Unscaled duals lambda_{i,v}. The owner-side dual lambda_{i,i} is the sum of per-link terms
  mu_{ij} that must equal -lambda_{j,i} (the copy holder's dual). Each packet therefore also carries the
  sender's copy duals, and the owner re-derives mu_{ij} from j's last dual plus the increment j applies
  when it receives the owner's current value. Under perfect delivery this is exactly 6.7. When packets are
  lost the owner's term is corrected by the next packet that arrives, so sum_i lambda_{i,v} = 0 is restored
  and cannot drift. A link's duals are updated only on the iteration's fresh packet. A stale (reused)
  value only enters the penalty terms.
* :class:`TwoExchange` (6.3): solve -> packet "copies" (u_v^(i) + w_{i,v} to each owner) -> every owner
  computes z_v = mean over {v} U N_v (summed in id order) -> packet "consensus" (z_v) -> scaled dual update
  w_{i,v} += u_v^(i) - z_v (only for z values received fresh this iteration) -> solve. Two rounds per iteration.

Over-relaxation a (``AdmmAgent``'s ``relaxation``) enters the dual and link/consensus updates as
a u^(k+1) + (1 - a) z^k. ``AdmmAgent(cfg, ...)`` picks the class by ``cfg.admm_variant`` (:data:`VARIANTS`).
Kept out: everything the variants share (:mod:`admm`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from .admm import _ZERO2, AdmmAgent, SlotStart, _sq
from .admm_types import AdmmPacket, AdmmWarm, Phase
from .config import AdmmVariant

__all__ = ["VARIANTS", "OneExchange", "TwoExchange"]

F = NDArray[np.float64]


class OneExchange(AdmmAgent):
    """6.7: one packet per iteration, unscaled duals, the link variables z_e as relaxed midpoints."""

    variant: ClassVar[AdmmVariant] = "one-exchange"
    rounds_per_iteration: ClassVar[int] = 1
    _SLOTS: ClassVar[dict[str, SlotStart]] = {
        **AdmmAgent._SLOTS, "_lam": "zero", "_mu": "zero", "_rx_own": "value", "_rx_copy": "own",
        "_rx_dual": "zero", "_rx_has_dual": "zero", "_mid_c": "value", "_mid_o": "own"}

    def _init_variant(self, warm: AdmmWarm, own0: F, part0: F) -> None:
        m = part0.shape[0]
        # copy duals lambda_{i,p}, owner-side link terms mu_{ip}, values received from p
        self._lam = self._warm_rows(warm.copy_duals)
        self._mu = self._warm_rows(warm.own_duals)
        self._rx_own = part0.copy()                     # u_p^(p)
        self._rx_copy = np.tile(own0, (m, 1))           # u_i^(p)
        self._rx_dual = -self._mu                       # lambda_{p,i}
        self._rx_has_dual = np.zeros(m, dtype=bool)
        self._mid_c = part0.copy()                      # edge variables z_e of the copy links (6.7)
        self._mid_o = np.tile(own0, (m, 1))             # and of the links to the holders of u_i

    def _hessian(self, m: int) -> F:
        rho = self._rho
        return np.concatenate([np.full(2, 2.0 + 2.0 * rho * m), np.full(2 * m, 2.0 * rho)])

    def _linear_term(self) -> tuple[F, F]:
        rho = self._rho
        f_own = -2.0 * self.problem.u_nom + self._mu.sum(axis=0) - 2.0 * rho * self._mid_o.sum(axis=0)
        f_cp = self._lam - 2.0 * rho * self._mid_c
        return f_own, f_cp

    def _value_packet(self) -> AdmmPacket:
        c = self._coupled
        Y, lam = self._Y.copy(), self._lam.copy()
        return self._packet("exchange", self._own, dict(zip(c, Y, strict=True)), dict(zip(c, lam, strict=True)))

    def _expected_phase(self, rnd: int) -> Phase:
        return "exchange"

    def _received(self, accepted: Sequence[AdmmPacket]) -> tuple[list[tuple[F, ...]], tuple[str, ...]]:
        me = self.rid
        return [(q.own, q.copies[me], q.duals.get(me, _ZERO2)) for q in accepted], ("_rx_own", "_rx_copy", "_rx_dual")

    def _stored(self, slots: list[int] | slice, accepted: Sequence[AdmmPacket]) -> None:
        self._rx_has_dual[slots] = [self.rid in q.duals for q in accepted]

    def _anchors(self) -> tuple[F, F]:
        return self._own, self._rx_own

    def _duals_out(self) -> tuple[dict[int, F], dict[int, F]]:
        c = self._coupled
        return {p: self._lam[k].copy() for k, p in enumerate(c)}, {p: self._mu[k].copy() for k, p in enumerate(c)}

    def _update(self, fresh: NDArray[np.bool_]) -> None:
        """6.7 step (3) on the links with a fresh packet, then the local residual terms (6.4)."""
        rho, own, a = self._rho, self._own, self._relax
        dc = self._Y - self._rx_own
        # the whole-array forms below do the same element operations as the masked ones (the common case)
        if fresh.all():
            self._lam += (a * rho) * dc
        else:
            self._lam[fresh] += (a * rho) * dc[fresh]
        mirror = fresh & self._rx_has_dual
        if mirror.all():
            self._mu[:] = -(self._rx_dual + (a * rho) * (self._rx_copy - own))
        else:
            self._mu[mirror] = -(self._rx_dual[mirror] + (a * rho) * (self._rx_copy[mirror] - own))
            plain = fresh & ~self._rx_has_dual  # partner sent no duals: accumulate locally (plain 6.7)
            if plain.any():
                self._mu[plain] += (a * rho) * (own - self._rx_copy[plain])
        do = own - self._rx_copy
        mc = (0.5 * a) * (self._Y + self._rx_own) + (1.0 - a) * self._mid_c
        mo = (0.5 * a) * (own + self._rx_copy) + (1.0 - a) * self._mid_o
        rc2 = float((dc * dc).sum())
        s2 = float(((mc - self._mid_c) ** 2).sum() + ((mo - self._mid_o) ** 2).sum())
        self._mid_c, self._mid_o = mc, mo
        lam_own = self._mu.sum(axis=0)
        self._record(r_copy=math.sqrt(rc2), r_local=math.sqrt(rc2 + float((do * do).sum())),
                     s=2.0 * rho * math.sqrt(s2),  # edge-based ADMM: penalty 2 rho, z = the link midpoints
                     y_norm=math.sqrt(_sq(own) + float((self._Y ** 2).sum())),
                     z_norm=math.sqrt(float((mc * mc).sum() + (mo * mo).sum())),
                     dual_norm=math.sqrt(float((self._lam ** 2).sum()) + _sq(lam_own)))


class TwoExchange(AdmmAgent):
    """6.3: a "copies" and a "consensus" packet per iteration, scaled duals w, the owners' consensus z."""

    variant: ClassVar[AdmmVariant] = "two-exchange"
    rounds_per_iteration: ClassVar[int] = 2
    _SLOTS: ClassVar[dict[str, SlotStart]] = {
        **AdmmAgent._SLOTS, "_Z": "value", "_W": "zero", "_Z_last": "value", "_rx_a": "own"}

    def _init_variant(self, warm: AdmmWarm, own0: F, part0: F) -> None:
        m = part0.shape[0]
        # consensus values, scaled duals, holders' u_i^(p) + w_{p,i} received by this owner
        self._z_own, self._z_own_last = own0.copy(), own0.copy()
        self._w_own = self._warm_value(self.rid, warm.own_duals, own_default=False)
        self._Z = part0.copy()
        self._W = self._warm_rows(warm.copy_duals)
        self._Z_last = part0.copy()
        self._rx_a = np.tile(own0, (m, 1))

    def _hessian(self, m: int) -> F:
        rho = self._rho
        return np.concatenate([np.full(2, 2.0 + rho), np.full(2 * m, rho)])

    def _linear_term(self) -> tuple[F, F]:
        rho = self._rho
        f_own = -2.0 * self.problem.u_nom - rho * (self._z_own - self._w_own)
        f_cp = -rho * (self._Z - self._W)
        return f_own, f_cp

    def _value_packet(self) -> AdmmPacket:
        c = self._coupled
        a = self._relax
        A = a * self._Y + (1.0 - a) * self._Z + self._W
        return self._packet("copies", self._own, {p: A[k] for k, p in enumerate(c)}, {})

    def _expected_phase(self, rnd: int) -> Phase:
        return "copies" if rnd % 2 == 1 else "consensus"

    def _received(self, accepted: Sequence[AdmmPacket]) -> tuple[list[tuple[F, ...]], tuple[str, ...]]:
        if accepted[0].phase == "copies":
            me = self.rid
            return [(q.copies[me],) for q in accepted], ("_rx_a",)
        return [(q.own,) for q in accepted], ("_Z",)

    def _iterate(self, cur: int, fresh: NDArray[np.bool_], partner_stopped: bool) -> AdmmPacket:
        if cur % 2 == 1:  # message A received: owner computes z_i
            if partner_stopped and not self.held and self._iter >= self.min_iter:
                return self._stop("partner")
            self._consensus()
            return self._packet("consensus", self._z_own, {}, {})
        return super()._iterate(cur, fresh, partner_stopped)  # message B received: the iteration's second half

    def _anchors(self) -> tuple[F, F]:
        return self._z_own, self._Z

    def _duals_out(self) -> tuple[dict[int, F], dict[int, F]]:
        return {p: self._W[k].copy() for k, p in enumerate(self._coupled)}, {self.rid: self._w_own.copy()}

    def _consensus(self) -> None:
        """6.3 step (3) at owner i: z_i = mean over {i} U N_i of (u_i^(v) + w_{v,i}), summed in id order."""
        pos = int(np.searchsorted(np.asarray(self._coupled, dtype=np.int64), self.rid))
        a = self._relax
        vals = np.insert(self._rx_a, pos, a * self._own + (1.0 - a) * self._z_own_last + self._w_own, axis=0)
        self._z_own = vals.sum(axis=0) / vals.shape[0]

    def _update(self, fresh: NDArray[np.bool_]) -> None:
        """6.3 step (4) for the z values received fresh (and the own z), then the local residual terms."""
        rho, a = self._rho, self._relax
        d_own = self._own - self._z_own
        self._w_own = self._w_own + a * self._own + (1.0 - a) * self._z_own_last - self._z_own
        D = self._Y - self._Z
        self._W[fresh] += (a * self._Y + (1.0 - a) * self._Z_last - self._Z)[fresh]
        r = math.sqrt(_sq(d_own) + float((D * D).sum()))
        s2 = _sq(self._z_own - self._z_own_last) + float(((self._Z - self._Z_last) ** 2).sum())
        self._z_own_last, self._Z_last = self._z_own.copy(), self._Z.copy()
        self._record(r_copy=r, r_local=r, s=rho * math.sqrt(s2),
                     y_norm=math.sqrt(_sq(self._own) + float((self._Y ** 2).sum())),
                     z_norm=math.sqrt(_sq(self._z_own) + float((self._Z ** 2).sum())),
                     dual_norm=rho * math.sqrt(_sq(self._w_own) + float((self._W ** 2).sum())))


VARIANTS: dict[AdmmVariant, type[AdmmAgent]] = {"one-exchange": OneExchange, "two-exchange": TwoExchange}
"""The class of each ``ControlConfig.admm_variant``: what ``AdmmAgent(cfg, ...)`` builds."""

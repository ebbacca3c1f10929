"""The machine's joint-rate lags, identified from the loop's own commands and estimated rates (docs/control.md,
"Tracking the plan").

The feedforward of :func:`wlctl.motion.streamer.joint_rate_command` inverts a first-order lag per axis (travel m/s,
boom rad/s, bucket rad/s) with time constant τ.  The loop measures it: each axis is taken as that lag with one period
of transport (the machine applies a command from its next cycle on),

    y_{k+1} − y_k = a·(u_{k−1} − y_k),    a = 1 − exp(−Δt/τ)                                     (1)

with u_{k−1} the command the loop sent in the previous cycle, y_k the estimated joint rate of cycle k, Δt the period
(the lag's exact response to a command held for a period; a = Δt/τ would make τ too long by Δt/2).
a is the least-squares slope over the cycles that drove the machine, the sums discounted by λ = exp(−Δt/memory) a
cycle so that the estimate follows a machine that changes (oil temperature, wear):

    a = Σ λ^(n−k) e_k Δy_k / Σ λ^(n−k) e_k²,    e_k = u_{k−1} − y_k,  Δy_k = y_{k+1} − y_k          (2)

The samples of a dig cycle count once it ended well: the loop commits them when a dig ends
(:meth:`LagEstimator.commit`) and discards them on a fault (:meth:`LagEstimator.discard`), so that a machine that did
not follow its commands (latched after a lost Rearm: the loop drives it in vain until its moves fault) does not make
its lags look longer.
A sample needs three consecutive slots (a late cycle's machine ran the command longer than Δt) and a cycle that
drove the machine (not IDLE or FAULT, where a stopped machine's rates say nothing of its lag).  An axis gets an
estimate only once its data excite it (Σλe² ≥ ``MIN_EXCITATION``) and eq. (1) explains at least ``MIN_R2`` of Δy's
variance, with τ in (0, ``TAU_MAX_S``]; else the configured τ stands.  The machine's acceleration limits and dead
band are not in eq. (1); on the simulator they bias it by a few per cent (docs/control.md, "Tracking the plan").
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

#: Σλe² (rate units², per axis) before an axis's estimate counts: ~100 cycles at 0.03 m/s or rad/s off its command.
MIN_EXCITATION = 0.1
#: Fraction of Δy's variance eq. (1) must explain.
MIN_R2 = 0.3
#: s, the longest lag taken as identified (a machine that does not follow at all looks like an infinite lag).
TAU_MAX_S = 2.0


class LagEstimator:
    """Eq. (2) per axis; :meth:`update` once per cycle, :meth:`commit` or :meth:`discard` per dig cycle,
    :meth:`time_constants` (of the committed samples) when the feedforward is retuned."""

    def __init__(self, period: float, memory_s: float):
        if not (math.isfinite(period) and period > 0 and math.isfinite(memory_s) and memory_s > 0):
            raise ValueError(f"need a period > 0 s and a memory > 0 s, got {period!r}, {memory_s!r}")
        self.period = float(period)
        self.discount = math.exp(-self.period / float(memory_s))
        self._sums = np.zeros((3, 3))  # per axis: Σλe², ΣλeΔy, ΣλΔy² of the committed samples
        self._pending = np.zeros((3, 3))  # the same, of the samples since the last commit or discard
        self._cycles: deque[tuple[int, np.ndarray, np.ndarray, bool]] = deque(maxlen=2)  # k−1, k: slot, u, y, drove
        self.samples = 0

    def update(self, slot: int, command, rates, driving: bool) -> None:
        """Cycle ``slot`` sent ``command`` (travel m/s, boom rad/s, bucket rad/s) with estimated joint ``rates`` (or
        None: no estimate); ``driving``: the loop drove the machine this cycle."""
        if rates is None:
            self._cycles.clear()
            return
        y = np.asarray(rates, dtype=float)
        if len(self._cycles) == 2:
            (slot_a, u_a, _, drove_a), (slot_b, _, y_b, _) = self._cycles
            if drove_a and slot_a + 1 == slot_b and slot_b + 1 == slot:  # eq. (1) with k = b: u_{k−1} = u_a
                e, dy = u_a - y_b, y - y_b
                self._sums *= self.discount
                self._pending *= self.discount
                self._pending += np.column_stack([e * e, e * dy, dy * dy])
                self.samples += 1
        self._cycles.append((int(slot), np.asarray(command, dtype=float), y, bool(driving)))

    def commit(self) -> None:
        """The samples since the last commit or discard count (a dig ended)."""
        self._sums += self._pending
        self._pending[:] = 0.0

    def discard(self) -> None:
        """The samples since the last commit or discard do not count (a fault)."""
        self._pending[:] = 0.0

    def time_constants(self, prior) -> tuple[float, float, float]:
        """τ per axis (s): eq. (1)'s where identified (module docstring), else ``prior``'s."""
        out = []
        for (see, sedy, sdydy), fallback in zip(self._sums, prior):
            a = sedy / see if see > 0 else 0.0
            explained = a * sedy / sdydy if sdydy > 0 else 0.0  # R² of the fit through the origin
            tau = -self.period / math.log1p(-a) if 0 < a < 1 else math.inf
            ok = see >= MIN_EXCITATION and explained >= MIN_R2 and tau <= TAU_MAX_S
            out.append(float(tau) if ok else float(fallback))
        return tuple(out)

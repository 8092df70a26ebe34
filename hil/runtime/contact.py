"""The runtime's contact state, judged on the conditioned force (``task.contact_threshold_N``).

Contact is made when the force exceeds the threshold, and lost when it has stayed below half of
it for ``task.contact_lost_after_s`` (an adhesive contact held at fd = 0 reads ~0 N plus noise:
a single low reading is not a loss). The hysteresis keeps noise at the threshold from toggling it.

Decisions taken here:

* Contact is judged only on a tared force: the loop (``hil.runtime.loop``) skips
  :meth:`ContactState.update` while ``Conditioner.is_tared`` is false. Before the tare the force
  is the sensor's static offset (1.5 N on the default rig, above its 1 N threshold), and a fault
  that ends ``init`` used to have that tick judge it: a ``contact_made`` with the untared force
  and x = null (issue 20). The mode alone (``!= init``) was a proxy for the tare and missed
  that path. A tare commanded during a run (in free space, by its guard) pauses the judgement
  for its frames too: its readings are about to be re-zeroed.
"""
from __future__ import annotations

import math

from hil.config.model import TaskConfig


class ContactState:
    """Contact made and lost, from the force each tick.

    Attributes:
        in_contact: the present state.
    """

    def __init__(self, task: TaskConfig) -> None:
        self.threshold_N = task.contact_threshold_N
        self._lost_after_s = task.contact_lost_after_s
        self.in_contact = False
        self._below_since = math.nan  # when the force last fell below half the threshold, s

    def update(self, t: float, f: float) -> str | None:
        """The change this tick: ``"made"``, ``"lost"`` or None."""
        thr = self.threshold_N
        if f >= 0.5 * thr:
            self._below_since = math.nan
        if not self.in_contact and f > thr:
            self.in_contact = True
            return "made"
        if self.in_contact and f < 0.5 * thr:
            if self._below_since != self._below_since:  # NaN: the force has just dropped
                self._below_since = t
            if t - self._below_since < self._lost_after_s - 1e-9:
                return None
            self.in_contact = False
            return "lost"
        return None

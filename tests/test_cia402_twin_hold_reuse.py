"""The CANopen twin reuses its drive's substep from one world step to the next while what it holds
(state, mode, targets, 0x6072) stays the same (issue 18 item 3, seed 000): the motor must move to
the bit as when the substep is made afresh every step, and a change of any of them must act."""
from __future__ import annotations

from typing import Any

from drivers.profiles import cia402 as p402
from test_cia402_bound_pdos import PERIOD_S, Pair as BoundPair


class Pair(BoundPair):
    """Twin and driver on one virtual channel, stepped one lockstep period at a time, counting the
    substeps the twin makes."""

    def __init__(self, *, fresh: bool) -> None:
        super().__init__(substep_s=2.5e-4)
        self.fresh = fresh
        self.made = 0
        hold = self.twin._control.hold

        def counted(*args: Any, **kwargs: Any) -> Any:
            self.made += 1
            return hold(*args, **kwargs)

        self.twin._control.hold = counted  # type: ignore[method-assign]

    def wait(self, force_N: float = 0.0) -> None:
        self.t_s += PERIOD_S
        if self.fresh:
            self.twin._hold_key = None  # the reference: a substep made afresh at every world step
        self.twin.advance_to(self.t_s, force_N)

    def state(self) -> tuple[float, ...]:
        m, c = self.twin.motor, self.twin._control
        return (m.theta_rad, m.omega_rad_per_s, c._integral, c.torque_Nm, float(c.limited))


def test_a_reused_substep_moves_the_motor_as_a_fresh_one_to_the_bit() -> None:
    reused, fresh = Pair(fresh=False), Pair(fresh=True)
    try:
        for p in (reused, fresh):
            p.driver.activate(p.wait)
        x0 = reused.twin.position_m
        steps = 0
        for i in range(600):
            # targets held for stretches (the substep reused), stepped (made afresh), pushed against
            x = x0 + (2e-4 if (i // 50) % 2 else -1e-4) + (1e-6 * i if i > 400 else 0.0)
            force = -15.0 if 200 <= i < 300 else 0.0
            for p in (reused, fresh):
                p.driver.read(p.t_s)
                p.driver.write({"position": x})
                p.wait(force)
            steps += 1
            assert reused.state() == fresh.state(), f"step {i}"
        for p in (reused, fresh):
            p.twin.sim_quick_stop()  # a state change with the targets held: the substep must follow it
        for _ in range(20):
            for p in (reused, fresh):
                p.wait()
            assert reused.state() == fresh.state()
        assert reused.twin.device.state is not p402.State.OPERATION_ENABLED  # the state change acted
        assert fresh.made >= steps and reused.made < steps / 2  # it was reused, and made again on changes
    finally:
        reused.close()
        fresh.close()


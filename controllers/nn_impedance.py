"""Neural-network impedance force control for a torque-mode drive (seed 000), and its baseline.

Seed 000 ("neural network force control", a large x-y table robot with 1:10 geared DC motors,
timing belts and a JR3 sensor, bumped wood and steel): a torque-based (inverse dynamics)
impedance controller with the stiffness gain set to zero in the force direction (section 4,
eq. 13), plus a two-layer network whose output is added to the commanded acceleration and is
trained online to drive the force error to zero (sections 5-6, eqs. 16, 27-32).
``network=False`` is the paper's comparison (section 8.1, "the performance of the modified
impedance force controller without neural network was tested"): the same law with phi = 0.

The paper's figures, which are this class's defaults (wood, section 8.1) or the ``PAPER_STEEL``
preset (section 8.2):

================  ==========================  =====================================
parameter          wood (default)              steel (``PAPER_STEEL``)
================  ==========================  =====================================
``kd_per_s``       4 ("KD = diag[4; 5]")       140 ("KD = diag[140; 5]")
KP (force dir.)    0 ("KP = diag[0; 85]")      0 (same); fixed by eq. 13 (k = 0)
``eta``            2.3e-5 ("eta = 0.000023")   1e-5 ("eta = 0.00001")
``alpha``          0.9 (section 6)             0.9
``n_hidden``       6 (section 6, "nH = 6")     6
``dt_s``           1/166 s (section 7)         1/166 s
================  ==========================  =====================================

The desired forces (5 N wood, 40 N steel) belong to the task, not to the controller.

Units reading. The paper states no units for KD, KP or eta and never gives M.

* ``KD = M^-1 B`` (eq. 5/16 write the gains as ``M^-1 B``, ``M^-1 K``) is taken in 1/s: the
  ratio b/m is independent of the length and force units, so only the time unit is read, and
  the paper gives its rate in Hz (read per period, KD = 140 would damp 140 times the velocity
  each period, far outside the stable 0 < KD dt < 2). The first entry is the force-controlled x axis (8.1: "pushing the wooden
  environment in x direction"); the y entries (KD = 5, KP = 85) belong to the feed axis.
* M, the desired inertia, is taken equal to the model inertia D-hat (``m_kg=None``, the
  default). Reasons: (1) the paper reports only ``M^-1 B`` and ``M^-1 K``, and with M = D-hat
  the force-direction law (4)+(16) needs no number beyond the robot model D-hat that eq. (4)
  needs anyway: ``F = fd - D-hat KD v + h-hat + D-hat phi``; the measured force cancels, so the baseline is force feed-forward with damping
  and the network's force-error training is the only force feedback, which is the paper's
  story (8.1: "large force tracking errors about 5 N" without it); (2) 8.2 calls KD = 140 "more
  over-damped" on steel, i.e. ``KD^2 > 4 k_e / m``: ``m > k_e / 4900`` kg, which for any
  steel contact of 1e5 N/m or more asks m > 20 kg, the size of the table's moving mass,
  not 1 kg (``M = I`` in SI) or 5 kg (at 20 kg the tests' 1e5 N/m steel is at zeta = 0.99).
* eta is taken as the paper's number in this code's SI units: eq. 31 moves the output bias by
  ``eta m v`` (m/s^2) for a force error v (N) and m in kg, so eta is in 1/kg^2, per update
  (one update per period, so the paper's figure belongs to 166 Hz; a rig at another rate
  scales it by ``166 dt_s`` to keep the same learning per second).

The learning-rate bound (why the previous ``eta < b (1 - alpha) dt / m^3`` was replaced).
Through the output bias alone (the one weight whose gradient is always 1) the network is an
integrator of the force error: in contact ``f = fd + m phi`` at rest, so the bias path has the
integral gain ``K_I = eta m^2 / ((1 - alpha) dt)`` (1/s), ``(1 - alpha)^-1`` being the momentum's
DC gain. On the ideal loop (exact D-hat and h-hat, continuous time) the contact dynamics are
``m s^3 + b s^2 + k_e s + K_I k_e = 0`` and Routh's test needs ``K_I < b / m = KD``::

    eta < eta_soft_max = KD (1 - alpha) dt / m^2          (Routh, soft contact)

With the paper's wood figures and M = D-hat = 20 kg that is 6.0e-6, a quarter of the
paper's 2.3e-5; the paper's eta passes it only for m < 10.2 kg (wood) or m < 91.8 kg (steel).
The earlier version enforced this bound, and so rejected the paper's eta. It must not: the
bound is the soft-contact limit only. The sampled loop, with the momentum lag, meets the Routh
value as ``k_e -> 0`` and tolerates more eta the stiffer the contact. Measured on the ideal
20 kg loop at 166 Hz, KD = 4, bias only: stable up to 1x the Routh value at 1e3 N/m (0.8x
decays, 1.25x grows), 1.5-2x at 1e4 N/m, 3-4x at 3e4 N/m, more than 6x at 1e5 N/m
(tests/test_nn_impedance.py checks the 1e3 and 1e5 points). A controller cannot know ``k_e``,
so a value above the Routh figure is not bad input. The bound enforced is the other end, the
fastest possible contact (force following ``m phi`` within one period): the bias update is
then ``d_k = -eta m^2 e_k + alpha d_{k-1}`` on the error ``e = phi - phi*``, whose
characteristic ``z^2 - (1 + alpha - eta m^2) z + alpha`` has both roots inside the unit circle
iff ``0 < eta m^2 < 2 (1 + alpha)``::

    eta < eta_max = 2 (1 + alpha) / m^2                  (enforced; 9.5e-3 at 20 kg)

Hidden weights only add to the gradient norm (it is at least the bias's 1), which acts as a
larger eta, and every slower contact measured lowered the limit; so above ``eta_max`` the
network cannot converge. ``eta_soft_max`` is exposed for rig design. At the defaults the
paper's wood eta is 3.8x ``eta_soft_max``: on a 1e4 N/m sheet the ideal loop is then unstable,
and on the simulated axis the contact cycles on and off (the paper too: "slipping leads to no
contact point. But it immediately regulates to maintain contact", 8.1). The steel eta is
0.05x its ``eta_soft_max``.

Measured on sim_devices/plants/torque.py at 166 Hz with these defaults
(tests/test_nn_impedance.py, |fd - f| after 2 s of 20 s, 1 mm bumps every 50 mm at 25 mm/s): wood-like 1e4 N/m at 5 N,
baseline 7.5 N max / 4.7 N RMS, network 7.8 / 4.1 N, both off the sheet for part of every bump
(41 % / 56 % of the time); steel-like 1e5 N/m at 40 N, baseline 18.7 / 14.3 N (the offset
b x'_e + friction), network 10.3 / 2.6 N, both in contact throughout. On stiffer steel
(2e5 N/m and up) the network variant loses contact and peaks at 180-310 N while the baseline
holds its 14.6-14.8 N RMS offset.

Per period, one axis (the force-controlled direction):

* velocity and acceleration estimates: ``v`` is the backward difference of ``obs.x_m`` through
  a first-order low-pass at ``velocity_cutoff_hz``; ``a`` is the backward difference of ``v``
  through the same filter. ``a`` is used only by the free-space training signal (eq. 27).
* commanded acceleration, eq. 16 (force direction) with k = 0 (eq. 13)::

      V = x''_e' + (fd - f + b e_dot') / m + phi,   e_dot' = x'_e' - v,   b = KD m

  The environment position is unknown to the controller (8.1: "the desired position for force
  controlled direction is not given"); as the paper does in 8.2 (``x'_e = x''_e = 0``), so
  ``V = (fd - f) / m - KD v + phi``.
* actuator force, eqs. 4/14 on one Cartesian axis (J = 1)::

      force_cmd = D_hat V + h_hat(v) + f,   h_hat(v) = b_hat v + fc_hat tanh(v / v_c)

* training signal: eq. 28 ``fd - f`` (N) in contact, eq. 27
  ``e'' + (b e_dot + k e + fd) / m = -a + fd / m - KD v`` (m/s^2) in free space.
* network (eq. 32, Fig. 2): ``N_INPUTS`` inputs, ``n_hidden`` bipolar-sigmoid hidden units
  ``g(s) = (1 - exp(-s)) / (1 + exp(-s)) = tanh(s / 2)``, one linear output ``phi`` (m/s^2).
* eq. 31: ``dw(t) = eta m (d phi / d w) v + alpha dw(t-1)``: gradient descent on
  J = v^2 / 2 (eq. 29) with d v / d phi = -m (eqs. 22, 30).

Sign convention: the paper writes ``e = x_e - x`` and ``f_e = k_e (x - x_e) >= 0`` (eq. 11), so
its x already points into the environment and f is compressive, as in the runtime. Its eqs.
(9)-(13) lost their minus signs in the seed text; they are read so that (11) is the stable
``m e'' + b e' + (k + k_e) e = -fd``.

Decisions taken here (where the paper is silent):

* The units reading and M = D-hat above; ``m_kg`` overrides M (kg) when a rig wants another.
* eta is per update and not rescaled with ``dt_s`` (the default is the paper's figure, which
  belongs to 166 Hz).
* Stability conditions enforced: ``kd_per_s > 0`` (eq. 13 needs b > 0), ``kd_per_s dt_s < 2``
  (the sampled damping loop ``v <- v - KD dt v``), ``eta < 2 (1 + alpha) / m^2`` (above).
* Network inputs (Fig. 2 is not in the text): ``[(fd - f) / force_scale_N,
  v / velocity_scale_mps, fd / force_scale_N, 1]``; the constant input gives the hidden units
  their biases, and the output has a bias weight too.
* eq. 32's slope symbol is lost in the text: slope 1 is used.
* Contact (which of eqs. 27/28 trains) is ``f > f_contact_N``. The command law uses the
  measured f in both phases (the free-space branch of (16) is the contact branch with
  f_e = 0), so V is continuous at the switch; only the training signal switches.
* The free-space signal (27) is in m/s^2 and the contact one (28) in N; the paper uses one
  eta and the factor m of eq. 31 for both, and so does this class.
* The update at period k uses v_k and the gradient of the forward pass of period k-1, whose
  output v_k measures; then the network runs forward on the new inputs.
* "Weights are randomly selected": uniform in [-s, s] from ``numpy.random.default_rng(seed)``,
  the hidden layer's ``s = init_scale_hidden`` drawn first, then the output layer's
  ``init_scale_output`` (each defaults to ``init_scale``); reset() re-draws them from the same
  seed, so every run starts from the same network. ``init_scale = 0`` leaves only the output
  bias learning (every other gradient stays zero), the pure integrator of the bound above.
* The unstated choices and the defaults the paper's own conditions argue for (the shipped
  defaults are today's, kept so recorded runs do not change; the rigs' notes show both):
  ``force_scale_N``: fd (5 N wood, 40 N steel; shipped 10 N), since the paper's force error is
  of the order of fd ("about 5 N" at fd = 5 N), so (fd - f) / fd and fd / fd are O(1) inputs.
  ``velocity_scale_mps``: the feed (the rigs' 25 mm/s; shipped 10 mm/s), the one speed the task
  fixes in advance. ``init_scale_hidden``: 1.0 (shipped 0.1): with O(1) inputs the four-input
  pre-activations then span about +-2, the bipolar sigmoid's useful range; at 0.1 the units stay
  nearly linear and tiny and the network is its output bias, the integrator above.
  ``init_scale_output``: 0.03 (shipped 0.1): the untrained output should move the contact by a
  small part of fd, m |phi_0| ~ 0.1 N at 20 kg against 0.6 N at 0.1. Measured (seed000 rigs'
  notes): the force scale decides steel (with 40 N the 19 Hz mode stays stable), the hidden scale
  helps wood and makes steel fault, and the output scale alone makes wood worse; so no one set
  of the four is best on both sheets, and none is shipped as the new default.
* D-hat 20 kg, b-hat 40 N s/m, fc-hat 0: a model that under-estimates the simulated axis
  (25 kg, 60 N s/m, 10 N Coulomb in sim_devices/plants/torque.py), as the paper's model did
  ("uncertainties ... back lash ... unbalanced actuation", section 7).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from controllers.base import Command, Controller, Observation, check_range

#: velocity scale of the tanh that smooths the Coulomb part of h-hat, m/s
COULOMB_SMOOTH_VEL_MPS = 1.0e-3
#: network input vector: force error, velocity, desired force, bias
N_INPUTS = 4
#: largest hidden layer accepted (the paper uses 6); keeps step() cheap
MAX_HIDDEN = 64
#: section 8.1 (bumped wood, fd = 5 N): KD = 4, eta = 2.3e-5; these are the class defaults
PAPER_WOOD: Mapping[str, float] = MappingProxyType({"kd_per_s": 4.0, "eta": 2.3e-5})
#: section 8.2 (bumped steel, fd = 40 N): KD = 140, eta = 1e-5
PAPER_STEEL: Mapping[str, float] = MappingProxyType({"kd_per_s": 140.0, "eta": 1.0e-5})


class NnImpedanceController(Controller):
    """Torque-based k = 0 impedance force control with an online neural compensator (seed 000).

    See the module docstring for the law, the paper's figures and the units reading.

    Attributes:
        m_kg: desired inertia M of eq. 13, kg (D-hat unless ``m_kg`` was given).
        b_Nspm: desired damping ``b = KD m``, N s/m.
        eta_max: the enforced learning-rate limit ``2 (1 + alpha) / m^2``, 1/kg^2.
        eta_soft_max: the Routh limit on a soft contact ``KD (1 - alpha) dt / m^2``, 1/kg^2
            (advisory: above it the ideal loop is unstable on soft contacts).
    """

    name: ClassVar[str] = "nn_impedance"
    command_kind: ClassVar[str] = "force"
    default_dt_s: ClassVar[float] = 1.0 / 166.0
    signal_names: ClassVar[tuple[str, ...]] = (
        "phi_mps2",
        "w_norm",
        "v_train",
        "v_contact_N",
        "v_free_mps2",
        "contact",
        "f_err_N",
        "e_dot_mps",
        "v_mps",
        "a_mps2",
        "V_mps2",
    )

    def __init__(
        self,
        dt_s: float = default_dt_s,
        *,
        kd_per_s: float = PAPER_WOOD["kd_per_s"],
        m_kg: float | None = None,
        m_hat_kg: float = 20.0,
        b_hat_Nspm: float = 40.0,
        fc_hat_N: float = 0.0,
        network: bool = True,
        n_hidden: int = 6,
        eta: float = PAPER_WOOD["eta"],
        alpha: float = 0.9,
        init_scale: float = 0.1,
        init_scale_hidden: float | None = None,
        init_scale_output: float | None = None,
        seed: int = 0,
        force_scale_N: float = 10.0,
        velocity_scale_mps: float = 0.01,
        f_contact_N: float = 0.5,
        velocity_cutoff_hz: float = 25.0,
    ) -> None:
        """Validate and store the parameters (all keyword-only, SI units; see the module doc).

        Args:
            dt_s: control period, s (the paper: 1/166 s).
            kd_per_s: the paper's KD = b/m in the force direction, 1/s (4 wood, 140 steel).
            m_kg: desired inertia M of eq. 13, kg; None takes M = D-hat (``m_hat_kg``).
            m_hat_kg: D-hat, the model's moving mass, kg.
            b_hat_Nspm: viscous part of h-hat, N s/m.
            fc_hat_N: Coulomb part of h-hat, N.
            network: use the neural compensator (False: the paper's k = 0 impedance baseline).
            n_hidden: hidden units (the paper: 6).
            eta: learning rate of eq. 31 per update, 1/kg^2 (the paper: 2.3e-5 wood, 1e-5
                steel); must be below ``2 (1 + alpha) / m^2``.
            alpha: momentum coefficient of eq. 31 (the paper: 0.9).
            init_scale: half-width of the uniform initial weights (both layers unless the
                per-layer keys below are given).
            init_scale_hidden: half-width of the hidden layer's initial weights (inputs to
                hidden units, their biases included); None takes ``init_scale``.
            init_scale_output: half-width of the output layer's initial weights and its bias;
                None takes ``init_scale``.
            seed: seed of the weight initialisation.
            force_scale_N: force scale of the network inputs, N.
            velocity_scale_mps: velocity scale of the network inputs, m/s.
            f_contact_N: measured force above which the axis counts as in contact, N.
            velocity_cutoff_hz: cutoff of the velocity/acceleration filters, Hz.

        Raises:
            ValueError: a parameter is out of range; the message names it, its value and the
                allowed range.
        """
        super().__init__(dt_s)
        inf = math.inf
        self.kd_per_s = check_range(
            "kd_per_s", kd_per_s, 0.0, 2.0 / self.dt_s, lo_open=True, hi_open=True,
            why="eq. 13 needs b/m > 0; the sampled damping loop needs kd_per_s * dt_s < 2",
        )
        self.m_hat_kg = check_range("m_hat_kg", m_hat_kg, 0.0, inf, lo_open=True, hi_open=True)
        if m_kg is None:
            self.m_kg = self.m_hat_kg
        else:
            self.m_kg = check_range("m_kg", m_kg, 0.0, inf, lo_open=True, hi_open=True)
        self.b_Nspm = self.kd_per_s * self.m_kg
        self.b_hat_Nspm = check_range("b_hat_Nspm", b_hat_Nspm, 0.0, inf, hi_open=True)
        self.fc_hat_N = check_range("fc_hat_N", fc_hat_N, 0.0, inf, hi_open=True)
        if not isinstance(network, bool):
            raise ValueError(f"parameter network = {network!r}: expected True or False")
        self.network = network
        if isinstance(n_hidden, bool) or not isinstance(n_hidden, int) or not 1 <= n_hidden <= MAX_HIDDEN:
            raise ValueError(f"parameter n_hidden = {n_hidden!r}: expected an int in [1, {MAX_HIDDEN}]")
        self.n_hidden = n_hidden
        self.alpha = check_range("alpha", alpha, 0.0, 1.0, hi_open=True, why="momentum must decay")
        m2 = self.m_kg * self.m_kg
        self.eta_max = 2.0 * (1.0 + self.alpha) / m2
        self.eta_soft_max = self.kd_per_s * (1.0 - self.alpha) * self.dt_s / m2
        self.eta = check_range(
            "eta", eta, 0.0, self.eta_max, hi_open=True,
            why="eta * m^2 < 2 * (1 + alpha): above it the output bias diverges even on an "
                "instantly responding contact",
        )
        self.init_scale = check_range("init_scale", init_scale, 0.0, 10.0)
        self.init_scale_hidden = self.init_scale if init_scale_hidden is None else check_range(
            "init_scale_hidden", init_scale_hidden, 0.0, 10.0)
        self.init_scale_output = self.init_scale if init_scale_output is None else check_range(
            "init_scale_output", init_scale_output, 0.0, 10.0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"parameter seed = {seed!r}: expected an int >= 0")
        self.seed = seed
        self.force_scale_N = check_range("force_scale_N", force_scale_N, 0.0, inf, lo_open=True, hi_open=True)
        self.velocity_scale_mps = check_range(
            "velocity_scale_mps", velocity_scale_mps, 0.0, inf, lo_open=True, hi_open=True
        )
        self.f_contact_N = check_range("f_contact_N", f_contact_N, 0.0, inf, hi_open=True)
        self.velocity_cutoff_hz = check_range(
            "velocity_cutoff_hz", velocity_cutoff_hz, 0.0, 0.5 / self.dt_s, lo_open=True, hi_open=True,
            why="below the Nyquist frequency 1/(2*dt_s)",
        )
        self._lp = 1.0 - math.exp(-2.0 * math.pi * self.velocity_cutoff_hz * self.dt_s)
        self._init_state(0.0)

    def _init_state(self, x_m: float) -> None:
        rng = np.random.default_rng(self.seed)
        nh, s1, s2 = self.n_hidden, self.init_scale_hidden, self.init_scale_output
        # two draws in this order, each uniform(-s, s): with s1 == s2 the weights are bit for bit
        # the single-scale ones of earlier versions (recorded runs depend on them)
        self._w1: list[list[float]] = [[float(w) for w in row] for row in rng.uniform(-s1, s1, (nh, N_INPUTS))]
        out = rng.uniform(-s2, s2, nh + 1)
        self._w2: list[float] = [float(w) for w in out[:nh]]
        self._b2 = float(out[nh])
        self._dw1 = [[0.0] * N_INPUTS for _ in range(nh)]
        self._dw2 = [0.0] * nh
        self._db2 = 0.0
        self._u = [0.0] * N_INPUTS
        self._h = [0.0] * nh
        self._have_pass = False
        self._x_prev = x_m
        self._v = 0.0
        self._a = 0.0
        self._phi = 0.0
        self._v_train = 0.0
        self._v_contact = 0.0
        self._v_free = 0.0
        self._contact = False
        self._f_err = 0.0
        self._V = 0.0

    def reset(self, obs: Observation) -> None:
        """Forget all state (filters, weights, momentum) and start from ``obs``."""
        self._init_state(float(obs.x_m))

    def weights(self) -> tuple[tuple[tuple[float, ...], ...], tuple[float, ...], float]:
        """Current weights: (hidden weights per unit, output weights, output bias)."""
        return tuple(tuple(r) for r in self._w1), tuple(self._w2), self._b2

    def _train(self, v: float) -> None:
        """One eq. 31 update with the stored forward pass (the one whose effect ``v`` measures)."""
        gain = self.eta * self.m_kg * v
        al = self.alpha
        u, h, w1, w2, dw1, dw2 = self._u, self._h, self._w1, self._w2, self._dw1, self._dw2
        for j in range(self.n_hidden):
            # d phi / d s_j = w2_j g'(s_j), g' = (1 - g^2) / 2; taken before w2_j moves
            back = gain * w2[j] * 0.5 * (1.0 - h[j] * h[j])
            row, drow = w1[j], dw1[j]
            for i in range(N_INPUTS):
                d = back * u[i] + al * drow[i]
                drow[i] = d
                row[i] += d
            d = gain * h[j] + al * dw2[j]
            dw2[j] = d
            w2[j] += d
        self._db2 = gain + al * self._db2
        self._b2 += self._db2

    def _forward(self, f_err_N: float, v_mps: float, fd_N: float) -> float:
        u = self._u
        u[0] = f_err_N / self.force_scale_N
        u[1] = v_mps / self.velocity_scale_mps
        u[2] = fd_N / self.force_scale_N
        u[3] = 1.0
        h = self._h
        phi = self._b2
        for j, row in enumerate(self._w1):
            g = math.tanh(0.5 * (row[0] * u[0] + row[1] * u[1] + row[2] * u[2] + row[3]))
            h[j] = g
            phi += self._w2[j] * g
        self._have_pass = True
        return phi

    def step(self, obs: Observation) -> Command:
        """Advance one period: estimate v, train (eq. 31), run the network, return the force.

        Args:
            obs: this period's observation (uses x_m, f_N, fd_N).

        Returns:
            Command with ``force_cmd_N`` set (actuator force, N, positive into the environment).
        """
        dt, lp, m, kd = self.dt_s, self._lp, self.m_kg, self.kd_per_s
        x, f, fd = obs.x_m, obs.f_N, obs.fd_N
        v_prev = self._v
        v = v_prev + lp * ((x - self._x_prev) / dt - v_prev)
        a = self._a + lp * ((v - v_prev) / dt - self._a)
        self._x_prev, self._v, self._a = x, v, a
        f_err = fd - f
        contact = f > self.f_contact_N
        self._v_contact = f_err
        self._v_free = fd / m - kd * v - a  # eq. 27 with k = 0, e = -x, e_dot = -v
        v_train = f_err if contact else self._v_free
        if self.network:
            if self._have_pass:
                self._train(v_train)
            phi = self._forward(f_err, v, fd)
        else:
            phi = 0.0
        V = f_err / m - kd * v + phi  # eq. 16 contact branch, x'_e' = x''_e' = 0
        h_hat = self.b_hat_Nspm * v + self.fc_hat_N * math.tanh(v / COULOMB_SMOOTH_VEL_MPS)
        self._phi, self._v_train, self._contact, self._f_err, self._V = phi, v_train, contact, f_err, V
        return Command(force_cmd_N=self.m_hat_kg * V + h_hat + f)

    def signals(self) -> tuple[float, ...]:
        """Current values of ``signal_names``, same order.

        ``v_train`` is the signal the last update used: N in contact (eq. 28), m/s^2 in free
        space (eq. 27). ``contact`` is 1.0 or 0.0; ``w_norm`` is the Frobenius norm of all
        weights; ``e_dot_mps`` is eq. 16's e_dot' = -v.

        Returns:
            The signal values as floats.
        """
        sq = self._b2 * self._b2
        for row in self._w1:
            for w in row:
                sq += w * w
        for w in self._w2:
            sq += w * w
        return (
            self._phi,
            math.sqrt(sq),
            self._v_train,
            self._v_contact,
            self._v_free,
            1.0 if self._contact else 0.0,
            self._f_err,
            -self._v,
            self._v,
            self._a,
            self._V,
        )

"""The plant of the virtual rig: the lab's calibrated twin (PyPI ``soft-robotic-arm``), unchanged.

Nothing of the arm is modelled here: :class:`Plant` turns DAC codes into the twin's commanded
pressures and its state into ADC inputs and rigid-body poses; the lab's hands on the sensing
column's valves (vent, charge, seal) and the bench faults (sensor errors, leaks) act on it too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pneumarc.errors import PneumaError
from pneumarc.sim import signal_chain

Topology = Literal["sealed", "coupled"]
TOPOLOGIES: tuple[Topology, ...] = ("sealed", "coupled")
# Our name -> the twin's: "parallel" is the paper's independently sealed topology.
TWIN_TOPOLOGY = {"sealed": "parallel", "coupled": "coupled"}
P0_MIN_PSI = 1.0
P0_MAX_PSI = 3.0
POUCHES = len(signal_chain.DEFAULT_POUCH_MAP)  # P1..P5 of the sensing column
STEP_HZ = 100  # the twin's control rate and the firmware's tick: one twin step per 10 ms
STEP_US = 1_000_000 // STEP_HZ

# Rigid bodies of the real rig (paper, Experimental Platform; lab logs: RB 1 about 0.10 m above
# RB 2). RB 2 sits on the arm's base, which the twin mounts at its "mount" body.
RB_TOP, RB_BASE, RB_TIP = 1, 2, 3
RIGID_BODY_NAMES: dict[int, str] = {RB_TOP: "RB 1", RB_BASE: "RB 2", RB_TIP: "RB 3"}
TOP_REFERENCE_ABOVE_BASE_M = 0.10
# The twin keeps a log of every step; dropping it now and then keeps long runs flat in memory.
_LOG_CLEAR_EVERY = 1000


@dataclass(frozen=True)
class RigidBodyPose:
    """One rigid body in Motive's frame: Y up, metres, quaternion in NatNet's x, y, z, w order."""

    id: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


def to_motive(
    pos_zup: Sequence[float], quat_wxyz: Sequence[float]
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """A MuJoCo pose (Z up; w, x, y, z) in Motive's default Y-up frame (x, y, z, w).

    The frames share X; Motive's Y is MuJoCo's Z and Motive's Z is MuJoCo's -Y, the same map
    as the lab's ``docs/hardware_integration.md`` (``mj = [o_x, -o_z, o_y]``) read backwards.
    It is a proper rotation (Rx(-90 deg)), so a quaternion keeps its scalar and its vector part
    turns like a position.

    >>> to_motive((1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))
    ((1.0, 3.0, -2.0), (0.0, 0.0, -0.0, 1.0))
    """
    x, y, z = pos_zup
    w, qx, qy, qz = quat_wxyz
    return (float(x), float(z), -float(y)), (float(qx), float(qz), -float(qy), float(w))


def bending_angle_deg(q1_xyzw: Sequence[float], q3_xyzw: Sequence[float]) -> float:
    """The paper's Eq. 3: theta = (180/pi) 2 acos(|w of q1^-1 (x) q3|), quaternions x, y, z, w."""
    x1, y1, z1, w1 = q1_xyzw
    x3, y3, z3, w3 = q3_xyzw
    # Scalar part of conj(q1) (x) q3 = w1 w3 + v1 . v3 (unit quaternions).
    w = w1 * w3 + x1 * x3 + y1 * y3 + z1 * z3
    return math.degrees(2.0 * math.acos(min(1.0, abs(w))))


def check_p0(p0_psi: float) -> float:
    """``p0_psi`` if the twin is calibrated for it, else a PneumaError naming the range."""
    p0 = float(p0_psi)
    if not (P0_MIN_PSI <= p0 <= P0_MAX_PSI) or math.isnan(p0):
        raise PneumaError(
            f"P0 = {p0_psi} psi is outside the twin's calibrated range {P0_MIN_PSI:g}-{P0_MAX_PSI:g} psi "
            "(soft-robotic-arm was fitted on sealed-column charges of 1, 2 and 3 psi)"
        )
    return p0


def check_pouch(pouch: int, what: str = "pouch") -> int:
    """``pouch`` if it is one of P1..P5 (1..5), else a PneumaError."""
    if isinstance(pouch, bool) or not isinstance(pouch, (int, np.integer)) or not 1 <= pouch <= POUCHES:
        raise PneumaError(f"{what}: {pouch!r} is not a pouch: expected 1..{POUCHES} (P1..P{POUCHES})")
    return int(pouch)


def check_leak_tau(tau_s: float, what: str = "leak time constant") -> float:
    """``tau_s`` if it is a time constant in seconds above 0 (inf: no leak), else a PneumaError."""
    tau = float(tau_s)
    if not tau > 0.0:
        raise PneumaError(f"{what}: {tau_s!r} is not a time constant: expected seconds above 0 (inf: no leak)")
    return tau


def check_topology(topology: str) -> str:
    if topology not in TOPOLOGIES:
        raise PneumaError(f"unknown topology {topology!r}: expected one of {', '.join(TOPOLOGIES)}")
    return topology


class Plant:
    """The twin, stepped with DAC codes, read out as ADC inputs and rigid-body poses.

    It turns the board's DAC codes into the
    three commanded pressures (:mod:`pneumarc.sim.signal_chain`), calls ``twin.step([p2, p3, p4])``
    once per 10 ms step, and turns what the twin returns into what the rig's sensors would give:

    - ``reservoir_pressures`` (the five sensing-column pouches, psi) -> the eight ADS1115 inputs in
      microvolts, through the transducer model and the firmware's pouch map. The twin's own
      documentation numbers them P1..P5 ("columns are pouches P1--P5"), which is the order used.
    - ``tip_pos`` / ``tip_quat`` (MuJoCo world frame: Z up, metres, quaternion w, x, y, z) -> the
      three OptiTrack rigid bodies of the real rig in Motive's default Y-up frame (see
      :func:`to_motive`): 1 the fixed top reference and 2 the arm's base, both fixed, 3 the end
      effector.

    The twin is calibrated on the paper's sealed-column charges P0 = 1, 2 and 3 psi (its
    calibration interpolates the charge-dependent relaxation over exactly those three points, and
    the lab states "the recorded validation range uses 1-3 psi reservoir charges"), so a P0
    outside 1..3 psi is refused rather than extrapolated.

    The column starts charged at P0 as the twin's calibration has it (its per-pouch charge gain
    and bias: P1 reads about 0.6 psi above P0) and sealed. :meth:`vent`, :meth:`charge` and
    :meth:`seal` are the operator's valves: vented or on a pressure source, every pouch is held at
    the source's pressure (0 psi gauge for the room) each step, through the twin's own
    ``set_reservoir_pressure`` with the charge set to exactly that pressure (one source behind
    open valves leaves no per-pouch bias), so the arm's bending does not move it; sealed again,
    the column keeps that charge and relaxes and leaks as the twin models from then on.

    Args:
        topology: ``sealed`` (the twin's ``parallel``) or ``coupled``.
        p0_psi: the sealed column's charge, within the twin's calibrated 1..3 psi.
        seed: the twin's own noise seed (sensor noise of the pouches), or None.
        pouch_map: which ADS1115 input each pouch drives, as the info frame encodes it.
        codes_one_step_early: the caller hands :meth:`step` the DAC codes held at the start of
            the step rather than at its end (the rig's pipelined loop, which steps the twin
            while the board runs). The twin's regulator transport delay (0.5 s) is then built one
            step shorter, so every code reaches the arm at the same simulated time as when it
            is handed over at the end of the step: the two give the same trajectory.
        sensor_faults: pouch number (1..5) -> its transducer's offset and gain error.
        leak_tau_s: pouch number (1..5) -> the time constant (s) its sealed charge leaks with,
            in place of the twin's calibrated one (:meth:`calibrated_leak_tau_s`).
    """

    def __init__(
        self,
        topology: Topology = "sealed",
        p0_psi: float = 2.0,
        seed: int | None = None,
        pouch_map: Sequence[int] = signal_chain.DEFAULT_POUCH_MAP,
        codes_one_step_early: bool = False,
        sensor_faults: Mapping[int, signal_chain.SensorFault] | None = None,
        leak_tau_s: Mapping[int, float] | None = None,
    ) -> None:
        self.topology = check_topology(topology)
        self.p0_psi = check_p0(p0_psi)
        self.pouch_map = tuple(pouch_map)
        self.sensor_faults = {check_pouch(p, "sensor fault"): f for p, f in (sensor_faults or {}).items()}
        leaks = {check_pouch(p, "leak"): check_leak_tau(tau) for p, tau in (leak_tau_s or {}).items()}
        try:
            import mujoco
            import soft_robotic_arm
        except ImportError as e:
            raise PneumaError(
                f"the virtual rig needs the twin ({e.name} is missing): pip install 'pneumarc[sim]'"
            ) from e
        overrides: dict[str, object] = {}
        calibrated = soft_robotic_arm.RobotCalibration.load().simulator_kwargs(TWIN_TOPOLOGY[topology], self.p0_psi)
        if leaks:
            taus = np.broadcast_to(np.asarray(calibrated["reservoir_leak_tau_s"], dtype=float), (POUCHES,)).copy()
            for pouch, tau in leaks.items():
                taus[pouch - 1] = tau
            overrides["reservoir_leak_tau_s"] = taus
        if codes_one_step_early:
            delay_steps = round(calibrated["actuator_delay_s"] * STEP_HZ)
            if delay_steps < 1:
                raise PneumaError("the twin has no regulator delay to absorb a step of the pipelined loop")
            overrides["actuator_delay_s"] = (delay_steps - 1) / STEP_HZ
        self.twin = soft_robotic_arm.make_calibrated_sim(
            reservoir_pressure_psi=self.p0_psi,
            topology=TWIN_TOPOLOGY[topology],
            control_hz=STEP_HZ,
            seed=seed,
            **overrides,
        )
        if codes_one_step_early and self.twin.actuator_delay_steps != delay_steps - 1:
            raise PneumaError(
                f"the twin took a regulator delay of {self.twin.actuator_delay_steps} steps, expected {delay_steps - 1}"
            )
        mount = mujoco.mj_name2id(self.twin.model, mujoco.mjtObj.mjOBJ_BODY, "mount")
        base_zup = [float(v) for v in self.twin.data.xpos[mount]]
        top_zup = (base_zup[0], base_zup[1], base_zup[2] + TOP_REFERENCE_ABOVE_BASE_M)
        identity = (1.0, 0.0, 0.0, 0.0)
        self._fixed = (
            RigidBodyPose(RB_TOP, *to_motive(top_zup, identity)),
            RigidBodyPose(RB_BASE, *to_motive(base_zup, identity)),
        )
        self._steps = 0
        self.commanded_psi: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._held_psi: float | None = None  # the source the open valves hold the column at; None: sealed
        self._take(self.twin.observe())

    def _take(self, obs: dict) -> None:
        self.reservoir_psi: tuple[float, ...] = tuple(obs["reservoir_pressures"].tolist())
        self.tip_pos: tuple[float, ...] = tuple(obs["tip_pos"].tolist())
        self.tip_quat: tuple[float, ...] = tuple(obs["tip_quat"].tolist())
        self.inputs_uv = signal_chain.pouch_inputs_uv(self.reservoir_psi, self.pouch_map, self.sensor_faults)

    # --- the operator's valves ------------------------------------------------------------
    @property
    def column(self) -> Literal["sealed", "vented", "charging"]:
        """The sensing column's valves: closed (``sealed``), open to the room, or open to a source."""
        if self._held_psi is None:
            return "sealed"
        return "vented" if self._held_psi == 0.0 else "charging"

    @property
    def max_charge_psi(self) -> float:
        """The highest pouch pressure the twin models (its ``p_max``)."""
        return float(self.twin.cfg.p_max)

    def calibrated_leak_tau_s(self) -> tuple[float, ...]:
        """The leak time constant (s) of each pouch's sealed charge, P1..P5, as the twin runs it."""
        return tuple(float(t) for t in np.broadcast_to(self.twin.reservoir_leak_tau, (POUCHES,)))

    def vent(self) -> None:
        """Opens the column to the room: every pouch at 0 psi gauge (plus the twin's sensor noise)."""
        self._hold(0.0)

    def charge(self, psi: float) -> None:
        """Connects the column to a pressure source at ``psi`` with the valves open: every pouch
        goes to ``psi`` and stays there."""
        psi = float(psi)
        if not 0.0 <= psi <= self.max_charge_psi:
            raise PneumaError(f"charge {psi:g} psi: expected 0..{self.max_charge_psi:g} psi, the twin's pouch range")
        self._hold(psi)

    def seal(self) -> None:
        """Closes the valves: the column keeps its charge and leaks as the twin models from now on
        (already sealed: nothing changes)."""
        self._held_psi = None

    def _hold(self, psi: float) -> None:
        self._held_psi = psi
        self._apply_hold()
        self._take(self.twin.observe())

    def _apply_hold(self) -> None:
        twin, psi = self.twin, self._held_psi
        assert psi is not None
        # The twin's own charge: the seal time, the deformation it reads against, the nominal charge.
        twin.set_reservoir_pressure(psi)
        charge = np.full(POUCHES, psi)  # then exactly the source's pressure, without its per-pouch charge bias
        twin.reservoir_charge = charge.copy()
        twin.reservoir_pressure[:] = charge
        twin.p_actual[twin.reservoir_column] = charge

    @property
    def time_s(self) -> float:
        """The twin's own clock (s): the number of steps times 10 ms, up to float rounding."""
        return float(self.twin.data.time)

    def step(self, dac_codes: Sequence[int]) -> None:
        """Advance the twin 10 ms with the regulators at ``dac_codes`` (segments 2, 3, 4)."""
        c0, c1, c2 = dac_codes
        to_psi = signal_chain.dac_code_to_psi
        self.commanded_psi = (to_psi(c0), to_psi(c1), to_psi(c2))
        obs = self.twin.step(list(self.commanded_psi))
        if self._held_psi is not None:  # the open valves hold the column at the source's pressure
            self._apply_hold()
            obs = self.twin.observe()
        self._take(obs)
        self._steps += 1
        if self._steps % _LOG_CLEAR_EVERY == 0:
            self.twin.clear_pressure_log()

    def rigid_bodies(self) -> tuple[RigidBodyPose, RigidBodyPose, RigidBodyPose]:
        """Rigid bodies 1, 2, 3 at the current state, in Motive's frame."""
        pos, quat = to_motive(self.tip_pos, self.tip_quat)
        return (*self._fixed, RigidBodyPose(RB_TIP, pos, quat))

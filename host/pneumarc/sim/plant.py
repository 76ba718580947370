"""The plant of the virtual rig: the lab's calibrated twin (PyPI ``soft-robotic-arm``), unchanged.

Nothing of the arm is modelled here: :class:`Plant` turns DAC codes into the twin's commanded
pressures and its state into ADC inputs and rigid-body poses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from pneumarc.errors import PneumaError
from pneumarc.sim import signal_chain

Topology = Literal["sealed", "coupled"]
TOPOLOGIES: tuple[Topology, ...] = ("sealed", "coupled")
# Our name -> the twin's: "parallel" is the paper's independently sealed topology.
TWIN_TOPOLOGY = {"sealed": "parallel", "coupled": "coupled"}
P0_MIN_PSI = 1.0
P0_MAX_PSI = 3.0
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
    """

    def __init__(
        self,
        topology: Topology = "sealed",
        p0_psi: float = 2.0,
        seed: int | None = None,
        pouch_map: Sequence[int] = signal_chain.DEFAULT_POUCH_MAP,
        codes_one_step_early: bool = False,
    ) -> None:
        self.topology = check_topology(topology)
        self.p0_psi = check_p0(p0_psi)
        self.pouch_map = tuple(pouch_map)
        try:
            import mujoco
            import soft_robotic_arm
        except ImportError as e:
            raise PneumaError(
                f"the virtual rig needs the twin ({e.name} is missing): pip install 'pneumarc[sim]'"
            ) from e
        overrides = {}
        if codes_one_step_early:
            calibrated = soft_robotic_arm.RobotCalibration.load().simulator_kwargs(TWIN_TOPOLOGY[topology], self.p0_psi)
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
        self._take(self.twin.observe())

    def _take(self, obs: dict) -> None:
        self.reservoir_psi: tuple[float, ...] = tuple(obs["reservoir_pressures"].tolist())
        self.tip_pos: tuple[float, ...] = tuple(obs["tip_pos"].tolist())
        self.tip_quat: tuple[float, ...] = tuple(obs["tip_quat"].tolist())
        self.inputs_uv = signal_chain.pouch_inputs_uv(self.reservoir_psi, self.pouch_map)

    @property
    def time_s(self) -> float:
        """The twin's own clock (s): the number of steps times 10 ms, up to float rounding."""
        return float(self.twin.data.time)

    def step(self, dac_codes: Sequence[int]) -> None:
        """Advance the twin 10 ms with the regulators at ``dac_codes`` (segments 2, 3, 4)."""
        c0, c1, c2 = dac_codes
        to_psi = signal_chain.dac_code_to_psi
        self.commanded_psi = (to_psi(c0), to_psi(c1), to_psi(c2))
        self._take(self.twin.step(list(self.commanded_psi)))
        self._steps += 1
        if self._steps % _LOG_CLEAR_EVERY == 0:
            self.twin.clear_pressure_log()

    def rigid_bodies(self) -> tuple[RigidBodyPose, RigidBodyPose, RigidBodyPose]:
        """Rigid bodies 1, 2, 3 at the current state, in Motive's frame."""
        pos, quat = to_motive(self.tip_pos, self.tip_quat)
        return (*self._fixed, RigidBodyPose(RB_TIP, pos, quat))

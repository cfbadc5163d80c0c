"""The simulated terminal: a seeded simulated person holding a simulated robot (docs/design.md §4).

The person is ``sample_group(seed, size=group, kind=population)[member]`` (member: the assigned
slot unless the spec names one). At each trial the robot is rebuilt at the start position, as a
therapist places the handle, and the person is drawn anew for the trial (seeds: the room layout
of ``game.seeds``); each tick is the headless runner's
(:class:`~devices.trial_session.PersonOnRobot`, written out in :meth:`SimDriver.advance`): the
terminal has stepped, then the arm pushes and the plant moves.
"""

from __future__ import annotations

from devices.agent.device_spec import DeviceSpec
from devices.agent.trial_setup import TrialSetup
from devices.interface import HapticDevice, HardwareId
from devices.people.human import SimulatedHuman
from devices.people.params import PersonParams
from devices.people.population import sample_group
from devices.simulated_robot import RobotParams, SimulatedRobot
from game.params import T_LOC_S
from game.seeds import device_human_seed, device_robot_seed


class SimDriver:
    def __init__(self, spec: DeviceSpec, dt_s: float = T_LOC_S) -> None:
        self.spec = spec
        self.dt_s = dt_s
        self._group = sample_group(spec.seed, size=spec.group, kind=spec.population)
        self.robot: SimulatedRobot | None = None
        self.human: SimulatedHuman | None = None
        #: This trial's robot and person, as the tick reads them (None before the first trial).
        self._plant: tuple[SimulatedRobot, SimulatedHuman] | None = None
        self._member: int | None = None

    def person(self, slot: int) -> PersonParams:
        spec = self.spec
        member = spec.member if spec.member is not None else slot
        if not 0 <= member < spec.group:
            raise ValueError(
                f"slot {member} has no simulated person in a group of {spec.group}; "
                f"start the agent with --device sim:group={member + 1} (or name a member)"
            )
        return self._group[member]

    def prepare(self, setup: TrialSetup) -> HapticDevice:
        person = self.person(setup.slot)
        member = self.spec.member if self.spec.member is not None else setup.slot
        # The robot is the same hardware every trial (its friction-compensation error is part of
        # it); the person's noise differs from trial to trial.
        robot = SimulatedRobot(
            device_robot_seed(self.spec.seed, member),
            RobotParams(),
            hand_mass_kg=person.hand_mass_kg,
            x0_m=setup.x0_m,
            dt_s=self.dt_s,
        )
        human = SimulatedHuman(
            person,
            device_human_seed(self.spec.seed, member, setup.trial),
            setup.target,
            dt_s=self.dt_s,
        )
        self.robot, self.human = robot, human
        self._plant = (robot, human)
        self._member = member
        return robot

    def hardware(self) -> HardwareId | None:
        """The simulated robot, named by the seed and group member that make it (the records
        then say which simulated unit ran); None before its first trial."""
        if self._member is None:
            return None
        return HardwareId("sim", f"seed={self.spec.seed},member={self._member}", "", "")

    def advance(self, t_game_s: float, box_x_m: float) -> None:
        plant = self._plant
        if plant is not None:
            # PersonOnRobot.advance written out, a Python call fewer in every 1 ms tick: the arm
            # pushes on the handle where it is now, then the carriage moves under that force.
            robot, human = plant
            robot.physics_step(human.step(t_game_s, robot.x_m, robot.v_m_s, box_x_m))

    def hold(self) -> None:
        # The simulated handle rests between trials: no physics, just no force.
        if self.robot is not None:
            self.robot.command_force(0.0)

    def shutdown(self) -> None:
        if self.robot is not None:
            self.robot.disable()

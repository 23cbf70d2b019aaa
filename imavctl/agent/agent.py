"""One agent: the modules of the paper's Fig. 2 wired together, stepped on injected time.

The same class runs in ``sim`` (lockstep, virtual clock, in-process bus, simulated driver) and in
``run`` (one process per agent, wall clock, Zenoh bus, remote driver); on a real drone only the
driver and the observation source differ (imavctl.platform.driver). Each module runs at its own
rate ([ref §2.2]); ``step(now_s)`` runs every module that is due.
"""

from __future__ import annotations

import math
from operator import attrgetter
from typing import cast

from imavctl.agent.agent_config import AgentConfig, ModuleRate
from imavctl.agent.controller_profile import ControllerProfile, load_controller_profile
from imavctl.agent.localization import Localization
from imavctl.agent.marker_detector import FrameDetectorSource, MarkerDetector
from imavctl.agent.mission_scheduler import MissionScheduler, SchedulerOutput
from imavctl.agent.obstacle_detector import ObstacleDetector
from imavctl.agent.pose_estimator import PoseEstimator
from imavctl.agent.safe_landing import SafeLanding
from imavctl.agent.safety_relocalize import RelocalizeWatch, position_std_m
from imavctl.agent.step_gap import StepGapGuard
from imavctl.agent.stuck_watch import StuckWatch
from imavctl.agent.supervisor import BatteryState, Supervisor, SupervisorConfig, SupervisorState
from imavctl.agent.trajectory_controller import TrajectoryController
from imavctl.agent.trajectory_planner import TrajectoryPlanner
from imavctl.agent.video_lag import VideoLag
from imavctl.agent.yaw_commander import YawCommander
from imavctl.arena.model import Arena
from imavctl.comms.bus import Bus
from imavctl.dsl.taskgraph import TaskGraph
from imavctl.geometry import body_to_world_xy, wrap_angle
from imavctl.messages import (
    HOVER_COMMAND,
    DroneCommand,
    FlightMode,
    LocalizationEstimate,
    MissionGoal,
    Navdata,
    Obstacles,
    OdometryEstimate,
    Trajectory,
)
from imavctl.planning.visibility import MarkerVisibility
from imavctl.platform.ardrone import LINK_LOSS_FAILSAFE
from imavctl.platform.camera import CameraModel
from imavctl.platform.driver import ControlLevel, Driver, ObservationSource, VelocityDriver

_NEXT_S = attrgetter("next_s")
_MARKER_ID = attrgetter("marker_id")
# the shared uncertainty of an untrusted pose is capped here (m): wider than any gap's bound for a
# drone at cruise speed, and a keep-out this wide already stops the neighbours near it
MAX_SHARED_UNCERTAINTY_M = 10.0
# Enum members read at the agent's step rate, as module constants (an enum class attribute read
# costs ~70 ns); the same objects.
_LANDED = FlightMode.LANDED
_ESTIMATOR_START_MODES = frozenset({FlightMode.TAKING_OFF, FlightMode.HOVERING, FlightMode.FLYING})
_LANDED_MODES = frozenset({FlightMode.LANDED, FlightMode.EMERGENCY})
_LANDED_STATES = frozenset({SupervisorState.LANDED, SupervisorState.EMERGENCY})
_SUP_EMERGENCY = SupervisorState.EMERGENCY
_LINK_LOST = SupervisorState.LINK_LOST_HOVERING
_MISSION_PAUSED = frozenset({_LINK_LOST, SupervisorState.RELOCALIZING})
_BATTERY_CRITICAL, _BATTERY_LOW = BatteryState.CRITICAL, BatteryState.LOW


class Agent:
    """One drone's on-board system (paper Fig. 2): estimators, supervisor, scheduler, planner,
    controller, stepped on the time the runtime passes in.

    Parameters
    ----------
    drone_id : int
        The drone's id in the swarm (1-based).
    arena : Arena
        The arena the mission flies in (known markers, poles, walls).
    graph : TaskGraph
        The compiled mission.
    driver : Driver
        The link to the vehicle: navdata and frames in, commands out.
    bus : Bus
        Pose sharing with the other agents.
    config : AgentConfig, optional
        Module rates (Hz) and whether to localize on markers.
    controller_profile : ControllerProfile, optional
        Controller gains; None: the default profile.
    pad_index : int, optional
        Take-off pad (index into the arena's pads); None: ``drone_id - 1``.
    planner : TrajectoryPlanner, optional
        A planner to use (e.g. sharing a roadmap with other agents); None: a new one.
    camera : CameraModel, optional
        The front camera of the default observation source; None: the AR Drone's.
    observation_source : ObservationSource, optional
        Where marker observations come from; None: the ArUco detector over the driver's frames.
    """

    def __init__(
        self,
        drone_id: int,
        arena: Arena,
        graph: TaskGraph,
        driver: Driver,
        bus: Bus,
        config: AgentConfig | None = None,
        *,
        controller_profile: ControllerProfile | None = None,
        pad_index: int | None = None,
        planner: TrajectoryPlanner | None = None,
        camera: CameraModel | None = None,
        observation_source: ObservationSource | None = None,
    ):
        self.drone_id = drone_id
        self.arena = arena
        self.graph = graph
        self.driver = driver
        self.bus = bus
        self.config = config or AgentConfig()
        rates = self.config.rates
        pad = arena.pad_for(drone_id - 1 if pad_index is None else pad_index)
        self.pad_pose = (pad.x, pad.y, 0.0, math.radians(pad.yaw_deg), 0.0, 0.0)

        settings = graph.settings
        self.supervisor = Supervisor(
            drone_id,
            SupervisorConfig(
                neighbour_timeout_s=settings.neighbour_timeout_s,
                offline_grace_s=settings.offline_grace_s,
                failsafe=self.config.link_loss_failsafe,
            ),
        )
        self.pose_estimator = PoseEstimator()
        self.localization: Localization | None = None
        self.observation_source: ObservationSource = observation_source or FrameDetectorSource(
            driver, MarkerDetector.for_arena(arena, camera)
        )
        self.obstacle_detector = ObstacleDetector(arena)
        # a drone holding its place for others turns its camera to the known markers
        self.yaw_commander = YawCommander(MarkerVisibility(arena, camera or CameraModel()))
        self.relocalize = RelocalizeWatch()  # ... and so does one whose position std grew
        self.planner = planner or TrajectoryPlanner(arena, drone_id=drone_id)
        tolerance = graph.settings.tolerance
        self.scheduler = MissionScheduler(
            graph,
            SafeLanding(
                arena,
                self.planner.roadmap.nodes,
                self.planner.inflation_m,
                self.planner.keepout_m,
                math.hypot(tolerance.x_m, tolerance.y_m),
                lambda: self.obstacles,
            ),
        )
        self.controller = TrajectoryController(controller_profile or load_controller_profile(None))
        # a platform closing its own velocity loop takes the position loop's velocity reference
        # and the localized pose for its estimator (external vision)
        self.velocity_driver: VelocityDriver | None = (
            cast(VelocityDriver, driver) if driver.control_level is ControlLevel.VELOCITY else None
        )

        self._rate_odometry = ModuleRate(rates.odometry_hz)
        self._rate_localization = ModuleRate(rates.localization_hz)
        self._rate_controller = ModuleRate(rates.controller_hz)
        self._rate_planner = ModuleRate(rates.planner_hz)
        self._rate_supervisor = ModuleRate(rates.supervisor_hz)
        self._rate_scheduler = ModuleRate(rates.scheduler_hz)
        self._rate_share = ModuleRate(rates.pose_share_hz)
        self._rates = (
            self._rate_odometry,
            self._rate_localization,
            self._rate_controller,
            self._rate_planner,
            self._rate_supervisor,
            self._rate_scheduler,
            self._rate_share,
        )

        self.navdata: Navdata | None = None
        self.odometry: OdometryEstimate | None = None
        self.estimate: LocalizationEstimate | None = None
        self.obstacles: Obstacles | None = None
        self.trajectory: Trajectory | None = None
        self.last_command = DroneCommand()
        self.yaw_ref_rad: float | None = None
        self.goal: MissionGoal | None = None
        self.controller_active = False
        self._odometry_started = False
        # what the mission scheduler asked for at its last step (None before the first)
        self.scheduler_output: SchedulerOutput | None = None
        self._operator_land = False
        self._low_battery_handled = False
        self.scheduler_suspended_for_link = False
        self.events: list[tuple[float, str]] = []
        self.stuck_watch = StuckWatch(graph.settings.stuck_timeout_s)
        self.markers_seen: set[int] = set()
        self.completion_time_s: float | None = None
        self.now_s = 0.0
        self.next_due_s = 0.0
        self.video_lag = VideoLag(self.config.video_lag_s) if self.config.video_lag_s else None
        self.step_gap = StepGapGuard(  # a frozen or starved agent re-localizes before flying on
            self.config.step_gap_fault_s,
            self.config.relocalized_sigma_m,
            # how long the drone flies its last command on its own (a failsafe not known to
            # land it is assumed to hover after the simulated drone's delay)
            (self.supervisor.config.failsafe or LINK_LOSS_FAILSAFE).hover_after_s,
        )

    # ---- the pose everything downstream uses ------------------------------------------------
    def pose(self) -> tuple[float, float, float, float, float, float]:
        """Localized pose (odometry before localization starts, the pad before take-off)."""
        if self.estimate is not None:
            return self.estimate.pose
        if self.odometry is not None:
            return self.odometry.pose
        return self.pad_pose

    def pose_uncertainty_m(self) -> float:
        """How far (m) the pose may be off, shared while it is not trusted (after a step gap,
        until re-localized): the localization's position std, widened at the gap by how far the
        drone may have gone; 0 while the pose is trusted (a fresh pose is taken as it is)."""
        if self.step_gap.untrusted_since_s is None:
            return 0.0
        if self.estimate is None:
            return self.step_gap.gap_std_m
        return min(position_std_m(self.estimate), MAX_SHARED_UNCERTAINTY_M)  # inf if not finite

    def velocity_world(self) -> tuple[float, float, float]:
        """Odometry velocity rotated into the localized frame (they differ by the yaw correction)."""
        if self.odometry is None:
            return (0.0, 0.0, 0.0)
        vx, vy, vz = self.odometry.velocity_mps
        if self.estimate is None:
            return (vx, vy, vz)
        dyaw = wrap_angle(self.estimate.pose[3] - self.odometry.pose[3])
        return (*body_to_world_xy(vx, vy, dyaw), vz)

    # ---- operator ---------------------------------------------------------------------------
    def operator(self, command: str) -> None:
        if command == "land":
            if self._operator_land:
                return  # the launcher repeats it until every drone is down: once is enough
            self._operator_land = True
            self.scheduler.abort_to_land()
            self.log_event(self.now_s, "operator: land")
        elif command == "emergency":
            self.driver.send_mode(self.supervisor.emergency())
            self.log_event(self.now_s, "operator: emergency stop")

    def log_event(self, now_s: float, text: str) -> None:
        self.events.append((now_s, text))

    # ---- the loop -----------------------------------------------------------------------------
    def step(self, now_s: float) -> None:
        """Run every module that is due at ``now_s``.

        Parameters
        ----------
        now_s : float
            Mission time (s): the virtual clock in ``sim``, the world's clock in ``run``. It must
            not decrease between calls. The runtime calls ``step`` again at ``next_due_s`` (s),
            the earliest time a module is due.
        """
        self.now_s = now_s
        gap_s = self.step_gap.gap(now_s)
        if gap_s is not None and self._odometry_started:
            speed_mps = math.hypot(*self.velocity_world()[:2])
            self.odometry, text = self.step_gap.after_gap(
                now_s, gap_s, speed_mps, self.pose_estimator, self.localization
            )
            self.log_event(now_s, text)
            if self.video_lag is not None:
                self.video_lag.reset()
        navdata = self.step_gap.fresh(self.driver.navdata())  # none from before a gap's end
        if navdata is not None:
            self.navdata = navdata
        flight_mode = self.navdata.mode if self.navdata else _LANDED

        # `late` (now_s + 1e-9 >= next_s) is ModuleRate.due's own test: called only when due
        late = now_s + 1e-9
        if late >= self._rate_odometry.next_s and self._rate_odometry.due(now_s):
            self._step_odometry(now_s, navdata, flight_mode)
        if late >= self._rate_localization.next_s and self._rate_localization.due(now_s):
            self._step_localization(now_s)
        if late >= self._rate_supervisor.next_s and self._rate_supervisor.due(now_s):
            self._step_supervisor(now_s, flight_mode)
        if late >= self._rate_scheduler.next_s and self._rate_scheduler.due(now_s):
            self._step_scheduler(now_s, flight_mode)
        if late >= self._rate_planner.next_s and self._rate_planner.due(now_s):
            self._step_planner(now_s)
        if late >= self._rate_controller.next_s and self._rate_controller.due(now_s):
            self._step_controller(now_s)
        if late >= self._rate_share.next_s and self._rate_share.due(now_s):
            intent = self.planner.waiting_for_xy()  # shared so a drone we wait on can yield
            uncertainty_m = self.pose_uncertainty_m()
            heading = self.planner.heading_for_xy()  # and one heading for a goal near ours waits
            self.bus.publish(
                self.supervisor.pose_message(now_s, self.pose(), intent, uncertainty_m, heading)
            )
        self.next_due_s = min(map(_NEXT_S, self._rates))

    def _step_odometry(
        self, now_s: float, navdata: Navdata | None, flight_mode: FlightMode
    ) -> None:
        if not self._odometry_started:
            # The original starts its estimators once the drone hovers after take-off [ref §4.10];
            # we start them as it takes off: in a draft the climb drifts (0.4 m in the real
            # profile), and an estimate started after it begins at the pad, off by that drift
            # with the pad's 5 cm sigma, so the localization gates out the markers that would
            # correct it (the lab and warehouse examples flew into walls that way).
            if self.navdata is not None and flight_mode in _ESTIMATOR_START_MODES:
                start_pose = (
                    self.pad_pose[0],
                    self.pad_pose[1],
                    self.navdata.altitude_m,
                    self.pad_pose[3],
                    0.0,
                    0.0,
                )
                self.pose_estimator.start(now_s, self.navdata, start_pose)
                self._odometry_started = True
                if self.config.use_localization:
                    self.localization = Localization(self.arena, start_pose)
                self.log_event(now_s, "estimators started")
            return
        resynced = self.step_gap.resync(
            now_s, navdata, self.last_command, self.pose_estimator, self.localization
        )
        if resynced is not None:
            self.odometry = resynced
            if self.video_lag is not None:
                self.video_lag.reset()
            return
        self.odometry = self.pose_estimator.step(now_s, navdata, self.last_command)
        if self.video_lag is not None:
            self.video_lag.record(self.odometry)
        if self.localization is not None:
            self.localization.predict(self.odometry)
            if self.velocity_driver is not None:
                fused = self.localization.estimate(now_s)
                self.velocity_driver.send_vision(now_s, fused.pose, fused.covariance)

    def _step_localization(self, now_s: float) -> None:
        # observed even before localization starts: a camera's frames keep coming regardless
        observations = self.step_gap.fresh(self.observation_source.observe(now_s))
        if self.localization is None or observations is None:
            return
        if observations.observations:
            if self.video_lag is not None:
                observations = self.video_lag.compensate(observations)
            self.localization.correct(observations)
            self.step_gap.corrected(self.localization)  # after a gap: do the markers agree?
            self.markers_seen.update(map(_MARKER_ID, observations.observations))
        self.estimate = self.localization.estimate(now_s)
        # refresh the obstacle map at the localization rate (the detector publishes only changes
        # above its tolerance, so the planner re-costs only when something really moved)
        self.obstacles = self.obstacle_detector.step(now_s, self.estimate.landmarks)

    def _step_supervisor(self, now_s: float, flight_mode: FlightMode) -> None:
        self.supervisor.receive(now_s, self.bus.receive(now_s))
        battery = self.navdata.battery_pct if self.navdata else None
        trusted, text = self.step_gap.trusted(now_s, self.estimate)
        if text:
            self.log_event(now_s, text)
        out = self.supervisor.step(
            now_s,
            self.navdata.mode if self.navdata else None,
            self.driver.link_ok(),
            battery,
            trusted,
        )
        for command in out.mode_commands:
            self.driver.send_mode(command)
        for text in out.events:
            self.log_event(now_s, text)
        if out.start_controller:
            self.controller.hold(self.pose())
            self.trajectory = None
            self.planner.reset()
        self.controller_active = out.controller_active
        # while the link to the drone is down (or its pose not trusted) it hovers on its own: the
        # mission clock stops
        paused = self.supervisor.state in _MISSION_PAUSED or self.supervisor.grounded is not None
        if paused:
            self.scheduler.suspend(now_s)
        elif self.scheduler_suspended_for_link:
            self.scheduler.resume(now_s)
        self.scheduler_suspended_for_link = paused
        if out.battery == _BATTERY_CRITICAL and not self._operator_land:
            self._operator_land = True
            self.scheduler.abort_to_land()
            self.log_event(now_s, "battery critical: landing now")
        elif out.battery == _BATTERY_LOW and not self._low_battery_handled:
            self._low_battery_handled = True
            self.scheduler.land_after_current_task()
            self.log_event(now_s, "battery low: landing after the current task")

    def _step_scheduler(self, now_s: float, flight_mode: FlightMode) -> None:
        occupied = self.supervisor.occupied_xy(now_s)  # landed drones occupy landing spots too
        out = self.scheduler.step(now_s, self.pose(), flight_mode, self.yaw_ref_rad, occupied)
        self.scheduler_output = out
        request = out.request
        # a flying drone over the pad: stay on the ground until it has passed
        if (
            request == "take_off"
            and flight_mode == FlightMode.LANDED
            and not self.planner.clear_to_take_off(
                self.pose()[:2], self.supervisor.neighbours(now_s), now_s
            )
        ):
            request = None
        self.supervisor.request(request)
        self.goal = out.goal
        for text in out.events:
            self.log_event(now_s, text)
        if out.finished and self.completion_time_s is None:
            self.completion_time_s = now_s
        pose = self.pose()
        lost, told = self.relocalize.step(self.estimate if self.controller_active else None)
        if told:
            self.log_event(now_s, told)
        hold = self.controller_active and (lost or self.planner.holding((pose[0], pose[1])))
        self.yaw_ref_rad = self.yaw_commander.step(now_s, pose, self.goal, hold)

    def _step_planner(self, now_s: float) -> None:
        if not self.controller_active:
            return
        point = self.goal.point if self.goal is not None else None
        neighbours = self.supervisor.neighbours(now_s)
        trajectory = self.planner.step(now_s, self.pose(), point, self.obstacles, neighbours)
        if trajectory is not None:
            self.trajectory = trajectory
            self.controller.set_trajectory(trajectory, now_s)
        stuck = self.stuck_watch.step(
            now_s, self.planner.last_status, self.goal, self.pose(), self.planner.last_plan
        )
        if stuck is not None:
            self.log_event(now_s, stuck)
            self.scheduler.abort_to_land()

    def _step_controller(self, now_s: float) -> None:
        if not self.controller_active or not self.driver.link_ok():
            self.last_command = HOVER_COMMAND
            return
        if self.velocity_driver is not None:
            # the odometry EKF's command model is attitude-level: a velocity platform's own
            # loops are seen only through its navdata, so its prediction runs on hover
            self.velocity_driver.send_velocity(
                self.controller.step_velocity(
                    now_s, self.pose(), self.velocity_world(), self.yaw_ref_rad
                )
            )
            return
        command = self.controller.step(now_s, self.pose(), self.velocity_world(), self.yaw_ref_rad)
        self.last_command = command
        self.driver.send_command(command)

    # ---- reporting ----------------------------------------------------------------------------
    @property
    def mission_completed(self) -> bool:
        out = self.scheduler_output
        return bool(
            out is not None
            and out.finished
            and not (self._operator_land or self.supervisor.grounded is not None)
            and self.stuck_watch.report is None
        )

    @property
    def finished(self) -> bool:
        out = self.scheduler_output
        landed = (
            self.navdata is not None
            and self.navdata.mode in _LANDED_MODES
            and self.supervisor.state in _LANDED_STATES
        )
        emergency = self.supervisor.state == _SUP_EMERGENCY
        return bool(
            (out is not None and out.finished and landed)
            or emergency
            or (self._operator_land and landed and self._odometry_started)
            # landed on its own, or never heard again after its failsafe must have landed it
            or (self.supervisor.grounded is not None and self.supervisor.state in _LANDED_STATES)
        )

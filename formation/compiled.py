"""The compiled closed loop: any team of fixed-base arms, joint and task-space edges.

:class:`CompiledFormation` runs :func:`formation.simulation.simulate`'s
sampled-data loop (same laws, zero-order hold, RK4 or semi-implicit Euler
plant, saturation, divergence and Ctrl-C handling, same
:class:`~formation.results.SimulationResult`) in ``formation/_native.cpp``'s
``Kernel``, with Pinocchio's RNEA, ABA and frame kinematics compiled into the
loop. :class:`formation.fast.FastFormation` uses it as its ``"native"``
backend; ``tests/test_compiled.py`` and ``tests/test_native.py`` hold its
trajectories equal to the per-robot reference path.

What it covers:

* robots whose joints are all revolute, prismatic (any axis,
  :data:`formation.native.JOINT_KINDS`) or continuous
  (:data:`formation.native.CONTINUOUS_AS_REVOLUTE`: angles in rad, their errors
  wrapped to (−π, π] as on the reference path), each with its own model and joint
  count (a UR5 and two 7-joint Pandas in one loop);
* :class:`~formation.constraints.JointSynchronization` edges (equal joint
  counts), :class:`~formation.constraints.FramePositionOffset` edges
  (``S (p_i − p_j) − d`` in the world frame, on any frames of the models) and
  :class:`~formation.constraints.FramePoseOffset` edges (``log6(T_d⁻¹ T_j⁻¹ T_i)``,
  six rows, with the exact Jacobian rates of :mod:`formation.log6`);
* exactly :class:`~formation.control.FormationRegulation`,
  :class:`~formation.control.FormationTracking` and
  :class:`~formation.control.DelayedFormationTracking`, with the tracking
  options (damped pseudo-inverse ``pinv_damping``, the null-space posture task
  of redundant followers, singularity warnings).

Other constraints stay on the general path.

Layout (what the kernel sees): robots in the graph's depth-first order, robot
i's joints at offset ``o_i`` of the flat state ``X = [q_1 … q_N, q̇_1 … q̇_N]``
(2M, ``M = Σ n_i``), torques ``U`` (M), residuals ``R`` (``Σ m_e``, edge e's rows
at offset ``r_e``). The recording arrays are these, one row per kept sample.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import os
import sys
import time

import numpy as np
import pinocchio as pin

from . import native
from .constraints import FramePoseOffset, FramePositionOffset, JointSynchronization
from .control.base import FormationController, RobotState
from .control.delayed import DelayedFormationTracking
from .control.regulation import FormationRegulation
from .control.tracking import FormationTracking, warn_singularity
from .errors import FastPathUnsupportedError, list_choices
from .imperfections import Imperfections
from .results import SimulationResult, ViewsByName
from .simulation import Observer, SimulationSettings, check_initial_states, observer_stride, run_settings

__all__ = ["AUTO_THREADS_MIN_JOINTS", "EDGE_KINDS", "CompiledFormation"]

#: ``num_threads="auto"`` uses every core from this many joints in the team, and only while the
#: machine has an idle core (1-minute load average ≤ cores − 1). Below it, or on a busy machine,
#: one thread: each sample has 2-3 parallel sections, and every one waits for the slowest thread;
#: a thread the OS has descheduled for another process costs a time slice each time (measured:
#: 500 arms at load 3 on 2 cores, 2 threads 18x slower than 1; idle, 1.8x faster at 5000 arms;
#: benchmarks/bench_threads.py).
AUTO_THREADS_MIN_JOINTS = 2000


def _to_stderr(message: str) -> None:
    print(f"formation: {message}", file=sys.stderr, flush=True)


#: Told ``"compiling generated dynamics for <robot> (once)"`` before a model's first compile
#: (a second to a few; cached afterwards): stderr by default; ``formation-run`` routes it to
#: its notes (silent with ``--quiet``); ``None`` says nothing.
compile_notice = _to_stderr


def _announce(message: str) -> None:
    if compile_notice is not None:
        compile_notice(message)


def _threads(requested: int | str, joints: int) -> int:
    """The thread count for ``requested`` (an int or ``"auto"``) and a team of ``joints`` joints."""
    if requested != "auto":
        if requested > 1 and not native.openmp_available():
            raise FastPathUnsupportedError(
                f"num_threads={requested}: this build of the compiled loop has no OpenMP (one thread only)"
            )
        return int(requested)
    forced = os.environ.get("FORMATION_THREADS", "").strip()
    if forced:  # e.g. 1 in each worker of a study that already runs one process per core
        if not forced.isdigit() or int(forced) < 1:
            raise FastPathUnsupportedError(f"FORMATION_THREADS must be a positive integer, got {forced!r}")
        return _threads(int(forced), joints)
    if joints < AUTO_THREADS_MIN_JOINTS or not native.openmp_available():
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    idle = cores - os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    return cores if cores > 1 and idle >= 1.0 else 1


def _pin_threads() -> bool:
    """Whether each thread of a run holds a core of its own (``FORMATION_PIN_THREADS``, default 1).

    Without it the OS here kept both threads of a 2-thread run on one of two idle cores for much
    of some runs (the loop up to 3.5x slower than on 1 thread); see formation/_spin_team.hpp.
    """
    value = os.environ.get("FORMATION_PIN_THREADS", "1").strip()
    if value not in ("0", "1"):
        raise FastPathUnsupportedError(f"FORMATION_PIN_THREADS must be 0 or 1, got {value!r}")
    return value == "1"


#: Constraint types the compiled loop evaluates, and their codes in ``_native.cpp`` (``Kernel::EdgeKind``).
EDGE_KINDS = {JointSynchronization: 0, FramePositionOffset: 1, FramePoseOffset: 2}

_SUPPORTED_CONTROLLERS = (FormationRegulation, FormationTracking, DelayedFormationTracking)
_AXIS_ROW = {"x": 0, "y": 1, "z": 2}


class CompiledFormation:
    """The arrays of one formation for the compiled loop; :meth:`run` simulates.

    Args:
        controller: a :class:`FormationRegulation`, :class:`FormationTracking`
            or :class:`DelayedFormationTracking` (exactly; no subclasses).
        num_threads: threads for each sample's per-robot work (integration and
            the laws: robots are independent within a sample under delayed
            propagation, level by level under instant propagation); ``"auto"``:
            every core once the team has :data:`AUTO_THREADS_MIN_JOINTS` joints and
            the machine has an idle core, else 1 (the environment variable
            ``FORMATION_THREADS`` overrides it).
            The results are the same bit for bit whatever the count.
        lanes: four robots of one model per generated call (SIMD lanes, where
            the CPU has AVX2: :mod:`formation.codegen.lanes`) for the plant's
            step and the law's dynamics; False calls them one robot at a time.
            The two differ by the vector ``sin``/``cos`` only (a few ulp).

    Raises:
        FastPathUnsupportedError: the extension is not built, or the formation has a
            controller, constraint or joint type the compiled loop does not compute.
    """

    backend = "native"

    def __init__(self, controller: FormationController, num_threads: int | str = 1, *, lanes: bool = True) -> None:
        native.require_native()
        if not (num_threads == "auto" or (isinstance(num_threads, int) and not isinstance(num_threads, bool) and num_threads >= 1)):
            raise FastPathUnsupportedError(f"num_threads must be a positive integer or 'auto', got {num_threads!r}")
        if type(controller) not in _SUPPORTED_CONTROLLERS:
            raise FastPathUnsupportedError(
                f"the compiled loop supports the controllers "
                f"{list_choices(c.__name__ for c in _SUPPORTED_CONTROLLERS)} exactly (no subclasses); "
                f"got {type(controller).__name__}: use formation.simulation.simulate"
            )
        self.controller = controller
        self.lanes = bool(lanes)
        graph = controller.graph
        self.graph = graph
        self.tracking = controller.propagates_reference
        self.delayed = controller.message_delay > 0
        # depth-first (parents first, each subtree contiguous): each thread's consecutive share of
        # the robots is whole subtrees but for a few, so little of a sample's data crosses between
        # the cores (breadth-first, an equal split cut 828 of a 5000-arm tree's 4999 edges)
        order = graph.depth_first_order
        self.order = order
        self.index = {name: k for k, name in enumerate(order)}
        self._in_graph_order = {name: self.index[name] for name in graph.robot_names}  # (the results' key order)
        N = len(order)

        # -- robots: joint counts, offsets into the flat state, compiled models ----------
        robots = [graph.robots[name] for name in order]
        self.sizes = np.array([robot.n for robot in robots], dtype=np.intp)
        self._sizes_list = self.sizes.tolist()
        self.offsets = np.concatenate(([0], np.cumsum(self.sizes)[:-1])).astype(np.intp)
        self.M = int(self.sizes.sum())
        self.num_threads = _threads(num_threads, self.M)
        #: per joint of the flat state's q half (M): 1 for a continuous joint (angle errors wrapped)
        self.continuous = np.concatenate([robot.coordinates.continuous for robot in robots]).astype(np.int64)
        # for results: the flags side by side in graph.robot_names order, and each robot's slice of them
        flags = [graph.robots[name].continuous for name in graph.robot_names]
        self._continuous_flat = np.concatenate(flags).astype(bool) if flags else np.zeros(0, dtype=bool)
        ends = np.cumsum([len(f) for f in flags], dtype=np.intp)
        self._continuous_slices = [(name, int(end - len(f)), int(end)) for name, f, end in zip(graph.robot_names, flags, ends)]
        self._graph_positions = {name: k for k, name in enumerate(graph.robot_names)}
        self._edge_names = [edge.name for edge in graph.edges]
        widths = {len(f) for f in flags}
        self._continuous_width = widths.pop() if len(widths) == 1 else None  # (one joint count: one table)
        self._dynamics = self._compiled_models(robots)
        self._frames: dict[tuple[int, str], int] = {}
        self._frame_list: dict[int, list] = {}  # per compiled model: (parent joint, placement) of its frames, in order

        # -- edges ---------------------------------------------------------------------
        E = len(graph.edges)
        kinds = np.empty(E, dtype=np.int64)
        dims = np.empty(E, dtype=np.int64)
        frame_ids = np.full((2, E), -1, dtype=np.int64)
        desired = np.tile(np.eye(4), (E, 1, 1))  # T_d⁻¹ of the frame-pose edges (identity elsewhere)
        self.edge_i = np.empty(E, dtype=np.int64)
        self.edge_j = np.empty(E, dtype=np.int64)
        offsets, rows, gains, wraps = [], [], [], []
        for k, edge in enumerate(graph.edges):
            constraint = edge.constraint
            kind = EDGE_KINDS.get(type(constraint))
            if kind is None:
                raise FastPathUnsupportedError(
                    f"edge {k} ({edge.name!r}) is a {type(constraint).__name__} ({constraint.kind!r}); the "
                    f"compiled loop supports {list_choices(c.kind for c in EDGE_KINDS)} edges: use "
                    "formation.simulation.simulate"
                )
            i, j = self.index[edge.i], self.index[edge.j]
            self.edge_i[k], self.edge_j[k] = i, j
            if kind == EDGE_KINDS[JointSynchronization]:
                if self.sizes[i] != self.sizes[j]:  # the graph refuses these too; the kernel needs it
                    raise FastPathUnsupportedError(f"edge {k} ({edge.name!r}) synchronises robots of different joint counts")
                m = int(self.sizes[i])
                offsets.append(np.broadcast_to(np.asarray(constraint.offset, dtype=float), (m,)))
                rows.append(np.zeros(m, dtype=np.int64))
                wraps.append(constraint.wrapped_rows(graph.robots[edge.i], graph.robots[edge.j]).astype(np.int64))
            else:
                if kind == EDGE_KINDS[FramePoseOffset]:
                    m = 6
                    offsets.append(np.zeros(m))
                    rows.append(np.zeros(m, dtype=np.int64))
                    desired[k] = constraint.desired_inverse.homogeneous
                else:
                    m = len(constraint.axes)
                    offsets.append(np.asarray(constraint.offset, dtype=float))
                    rows.append(np.array([_AXIS_ROW[a] for a in constraint.axes], dtype=np.int64))
                wraps.append(np.zeros(m, dtype=np.int64))
                frame_ids[0, k] = self._frame(i, constraint.frame_i)
                frame_ids[1, k] = self._frame(j, constraint.frame_j)
            kinds[k], dims[k] = kind, m
            gains.append(np.asarray(graph.edge_gain(k), dtype=float).reshape(m, m))
        self.edge_kind, self.edge_dim, self.frame_ids = kinds, dims, frame_ids
        self.edge_desired = desired
        #: per robot (the kernel's depth-first order): whether its dynamics and frames run generated code
        #: (formation.codegen) or Pinocchio's generic algorithms, and why not
        self.generated, self.codegen_notes = self._generate(robots)
        self.edge_rows_at = np.concatenate(([0], np.cumsum(dims)[:-1])).astype(np.intp)
        self.R_size = int(dims.sum())
        self.edge_offset = np.concatenate(offsets) if E else np.zeros(0)
        self.edge_rows = np.concatenate(rows) if E else np.zeros(0, dtype=np.int64)
        self.edge_gains = np.concatenate([g.ravel() for g in gains]) if E else np.zeros(0)
        self.edge_wrap = np.concatenate(wraps) if E else np.zeros(0, dtype=np.int64)

        # -- gains and limits ------------------------------------------------------------
        self.damping = np.concatenate([np.asarray(controller.damping[name], dtype=float).ravel() for name in order])
        self.effort_limit = np.concatenate([np.asarray(robot.model.effortLimit, dtype=float) for robot in robots])
        self.base_rotation = np.array([robot.base_placement.rotation for robot in robots]).reshape(N, 3, 3)
        self.base_translation = np.array([robot.base_placement.translation for robot in robots]).reshape(N, 3)
        n_leader = int(self.sizes[0])
        followers = max(N - 1, 0)
        if self.tracking:
            self.parent = np.empty(followers, dtype=np.int64)
            self.parent_edge = np.empty(followers, dtype=np.int64)
            for k, name in enumerate(order[1:]):
                incidence = graph.parent_incidence(name)
                self.parent[k] = self.index[incidence.other]
                self.parent_edge[k] = incidence.edge
        else:
            self.parent = np.zeros(followers, dtype=np.int64)
            self.parent_edge = np.zeros(followers, dtype=np.int64)
        self._kernel_arguments = dict(
            robots=self._dynamics,
            base_rotation=self.base_rotation,
            base_translation=self.base_translation,
            edge_i=self.edge_i,
            edge_j=self.edge_j,
            edge_kind=self.edge_kind,
            edge_dim=self.edge_dim,
            edge_offset=self.edge_offset,
            edge_rows=self.edge_rows,
            frame_i=self.frame_ids[0].copy(),
            frame_j=self.frame_ids[1].copy(),
            edge_gains=self.edge_gains,
            damping=self.damping,
            tracking=self.tracking,
            delayed=self.delayed,
            leader_stiffness=(np.zeros((n_leader, n_leader)) if self.tracking
                              else np.asarray(controller.leader_stiffness, dtype=float)),
            lam=np.asarray(controller.lam, dtype=float) if self.tracking else np.zeros((n_leader, n_leader)),
            beta=np.array([controller.beta[name] for name in order]) if self.tracking else np.zeros(N),
            epsilon=np.array([controller.epsilon[name] for name in order]) if self.tracking else np.zeros(N),
            parent=self.parent,
            parent_edge=self.parent_edge,
            pinv_damping=controller.pinv_damping if self.tracking else 0.0,
            posture_gain=controller.posture_gain if self.tracking else 0.0,
            postures=(np.concatenate([controller.postures[name] for name in order]) if self.tracking
                      else np.zeros(self.M)),
            singularity_threshold=controller.singularity_threshold if self.tracking else 0.0,
            continuous=self.continuous,
            edge_wrap=self.edge_wrap,
            edge_desired=np.ascontiguousarray(self.edge_desired),
        )

    def _compiled_models(self, robots) -> list:
        """One compiled model per robot, in the kernel's depth-first order (robots with equal models share one)."""
        unique: list[tuple[pin.Model, object]] = []
        dynamics = []
        for robot in robots:
            for known, compiled in unique:
                if robot.model == known:
                    dynamics.append(compiled)
                    break
            else:
                compiled = native.dynamics_from_model(robot.model, robot.name)
                unique.append((robot.model, compiled))
                dynamics.append(compiled)
        return dynamics

    @property
    def dynamics_label(self) -> str:
        """``"generated"``, ``"generic"`` (Pinocchio's algorithms) or ``"mixed"``, for the run's settings."""
        if all(self.generated):
            return "generated"
        return "generic" if not any(self.generated) else "mixed"

    def _generate(self, robots) -> tuple[list[bool], list[str]]:
        """Use generated straight-line code for every distinct model that formation.codegen writes.

        The first run of a new model compiles it (a second to a few, said once on stderr); later
        runs find it in the cache. Models it does not write keep Pinocchio's generic algorithms
        (the reason is in :attr:`codegen_notes`); ``FORMATION_CODEGEN=0`` turns it off.
        """
        if os.environ.get("FORMATION_CODEGEN", "").strip().lower() in ("0", "false", "no", "off"):
            return [False] * len(robots), ["generated dynamics off (FORMATION_CODEGEN=0)"]
        try:
            from . import codegen
        except ImportError as error:  # casadi is a dependency; a broken install keeps the generic path
            return [False] * len(robots), [f"no generated dynamics: {error}"]
        notes: list[str] = []
        done: dict[int, bool] = {}
        for i, robot in enumerate(robots):
            compiled = self._dynamics[i]
            if id(compiled) not in done:
                try:
                    path = codegen.library_path(
                        robot.model, frames=self._frame_list.get(id(compiled), []), name=robot.name, on_compile=_announce
                    )
                    compiled.use_generated(str(path))
                    done[id(compiled)] = True
                except codegen.CodegenUnavailable as error:
                    notes.append(f"robot {robot.name!r}: Pinocchio's generic algorithms ({error})")
                    done[id(compiled)] = False
        return [done[id(self._dynamics[i])] for i in range(len(robots))], notes

    def _frame(self, i: int, name: str) -> int:
        """The compiled model's index of robot i's frame ``name`` (added once per model and name)."""
        robot = self.graph.robots[self.order[i]]
        compiled = self._dynamics[i]
        key = (id(compiled), name)
        if key not in self._frames:
            frame = robot.model.frames[robot.frame_id(name)]
            self._frames[key] = compiled.add_frame(int(frame.parentJoint), frame.placement.homogeneous)
            self._frame_list.setdefault(id(compiled), []).append((int(frame.parentJoint), pin.SE3(frame.placement)))
        return self._frames[key]

    # -- the run ---------------------------------------------------------------------------

    def run(
        self,
        settings: SimulationSettings,
        initial: Mapping[str, RobotState] | None = None,
        observers: Sequence[Observer] = (),
        imperfections: Imperfections | None = None,
    ) -> SimulationResult:
        """Simulate like :func:`formation.simulation.simulate` (observers as in :class:`~formation.fast.FastFormation`).

        ``imperfections`` as there: the same draws, the same plants, the same deliveries.
        """
        graph, M = self.graph, self.M
        X = np.zeros(2 * M) if initial is None else self._initial_state(initial)
        world = imperfections.effective(self.controller) if imperfections is not None else None
        samples = settings.samples
        times = np.arange(samples + 1) * settings.control_period  # t_k = k Δt, as the reference
        ref_p, ref_v, ref_a = self.controller.reference.sample_many(times)
        capacity = samples // settings.record_every + 1
        # sample-major rows (the kernel's record()): the result's per-robot arrays are views of their
        # columns. One block from the pool, which keeps a finished run's block for the next one
        # (formation.native.record_pool: fresh pages would fault in the loop, one at a time).
        shapes = {"k": ((capacity,), np.int64), "X": ((capacity * 2 * M,), float), "U": ((capacity * M,), float),
                  "R": ((capacity * self.R_size,), float)}
        if not self.tracking:
            shapes["V"] = ((capacity,), float)
        if world is not None and world.sensing is not None:
            shapes["Y"] = ((capacity * 2 * M,), float)
        records = {"V": None, "Y": None} | native.record_arrays(shapes, threads=self.num_threads)
        kernel = native.kernel(
            **self._kernel_arguments,
            control_period=settings.control_period,
            step=settings.step,
            substeps=settings.substeps,
            rk4=settings.integrator == "rk4",
            saturate=settings.saturate_torques,
            effort_limit=self.effort_limit,
            state_limit=-1.0 if settings.state_limit is None else float(settings.state_limit),
        )
        draws = self._world(kernel, world, samples + 1)
        if self.num_threads > 1:
            kernel.set_threads(self.num_threads)
            kernel.set_pin_threads(_pin_threads())
        if not self.lanes:
            kernel.set_lanes(False)
        #: the last run's plant steps: (lane calls of four robots, robots stepped alone) per sample
        self.plant_lane_plan = tuple(kernel.plant_lane_plan())
        U, R = np.zeros(M), np.zeros(self.R_size)
        kernel.start(
            X=X, U=U, R=R,
            ref_p=np.ascontiguousarray(ref_p, dtype=float),
            ref_v=np.ascontiguousarray(ref_v, dtype=float),
            ref_a=np.ascontiguousarray(ref_a, dtype=float),
            rec_k=records["k"], rec_X=records["X"], rec_U=records["U"], rec_R=records["R"],
            rec_V=records["V"] if records["V"] is not None else np.empty(0),
            record_every=settings.record_every,
            rec_Y=records["Y"] if records["Y"] is not None else np.empty(0),
            **draws,
        )
        start = time.perf_counter()
        status, reason = self._loop(kernel, settings, X, U, tuple(observers))
        #: seconds of the last run spent in the sample loop itself (the C++ kernel, and the
        #: observers' calls): what threads and generated code speed up (benchmarks/)
        self.loop_seconds = time.perf_counter() - start
        return self._result(settings, status, reason, times, ref_p, ref_v, records, kernel.count, world)

    def _world(self, kernel, world: Imperfections | None, rows: int) -> dict:
        """Give the kernel the plants, delays and sensors of ``world``; the draws of this run for ``start``."""
        none = dict(message_lost=np.empty(0, dtype=np.int64), state_lost=np.empty(0, dtype=np.int64),
                    noise_q=np.empty(0), noise_v=np.empty(0))
        if world is None:
            return none
        graph, order = self.graph, self.order
        plants, viscous, coulomb = [], np.zeros(self.M), np.zeros(self.M)
        for i, name in enumerate(order):
            error = world.model_errors.get(name)
            if error is None:
                plants.append(self._dynamics[i])
                continue
            robot = graph.robots[name]
            plants.append(native.dynamics_from_model(error.plant(robot).model, name))
            at = slice(int(self.offsets[i]), int(self.offsets[i] + self.sizes[i]))
            viscous[at], coulomb[at] = error.friction(robot.n)
        friction = bool(viscous.any() or coulomb.any())
        network, sensing = world.network, world.sensing
        E = len(graph.edges)
        if network is not None:
            message_delay, state_delay = network.message_delays, network.state_delays
        else:
            message_delay = np.full(E, self.controller.message_delay if self.tracking else 0, dtype=np.int64)
            state_delay = np.zeros(E, dtype=np.int64)
        resolution = np.zeros(self.M)
        if sensing is not None:
            for i, name in enumerate(order):
                sensor = sensing.sensors.get(name)
                if sensor is not None:
                    resolution[int(self.offsets[i]):int(self.offsets[i] + self.sizes[i])] = sensor.q_resolution
        kernel.set_world(
            plants=plants if world.model_errors else [],
            viscous=viscous if friction else np.empty(0),
            coulomb=coulomb if friction else np.empty(0),
            message_delay=np.asarray(message_delay, dtype=np.int64),
            state_delay=np.asarray(state_delay, dtype=np.int64),
            q_resolution=resolution,
            sensing=sensing is not None,
            networked=network is not None and network.networked_states,
        )
        draws = dict(none)
        if network is not None:
            lost = network.draw(rows)
            draws["message_lost"] = np.ascontiguousarray(lost.message_lost, dtype=np.int64)
            draws["state_lost"] = np.ascontiguousarray(lost.state_lost, dtype=np.int64)
        if sensing is not None:
            sizes = {name: robot.n for name, robot in graph.robots.items()}
            noise = sensing.draw(graph.robot_names, sizes, rows)
            draws["noise_q"] = np.ascontiguousarray(np.concatenate([noise[name].q for name in order], axis=1))
            draws["noise_v"] = np.ascontiguousarray(np.concatenate([noise[name].v for name in order], axis=1))
        return draws

    def _loop(self, kernel, settings, X, U, observers) -> tuple[str, str]:
        """The sample loop in C++: whole, or a stride of samples per call when observers must be told."""
        samples, dt = settings.samples, settings.control_period
        # Observers are told at samples 0, stride, 2 stride, … and the last one (see observer_stride).
        stride = observer_stride(observers, dt) if observers else samples + 1
        k, end = 0, 1
        try:
            while True:
                status, last = kernel.run(k, end, k > 0)
                self._warn_singularities(kernel)
                if status == native.STATUS_BAD_STATE:  # (last − 1) Δt + Δt: the time as the other loops print it
                    t = (last - 1) * dt + dt
                    return "diverged", f"{self._divergence(X, settings.state_limit)} at t = {t:.6g} s"
                if status == native.STATUS_BAD_TORQUE:
                    robot = self._first_bad_torque(U)
                    return "diverged", f"non-finite torque of robot {robot!r} at t = {last * dt:.6g} s"
                if observers:
                    self._notify(observers, last, last * dt, X, U)
                if end == samples + 1:
                    return "completed", ""
                k, end = end, min(end + stride, samples + 1)
        except KeyboardInterrupt:
            self._warn_singularities(kernel)
            return "interrupted", "interrupted by the user (SIGINT)"

    def _warn_singularities(self, kernel) -> None:
        """The reference's :class:`~formation.errors.SingularityWarning`, once per robot and controller."""
        for i, _k, sigma in kernel.take_singularities():
            warn_singularity(self.controller, self.order[i], sigma)

    def _initial_state(self, initial: Mapping[str, RobotState]) -> np.ndarray:
        """The flat state X = (q, q̇) of the kernel's robot order, from the states by name."""
        def pack(states):
            q = [np.asarray(states[name].q, dtype=float) for name in self.order]
            v = [np.asarray(states[name].v, dtype=float) for name in self.order]
            n = self._sizes_list
            if any(x.shape != (k,) for x, k in zip(q, n)) or any(x.shape != (k,) for x, k in zip(v, n)):
                return None
            return np.concatenate(q + v) if self.M else np.zeros(0)

        try:  # (at thousands of robots the checks of check_initial_states cost more than the loop)
            X = pack(initial)
        except (KeyError, TypeError, ValueError, AttributeError):
            X = None
        # else the error that names the robot (check_initial_states raises it)
        return X if X is not None else pack(check_initial_states(self.graph, initial))

    def _slices(self, name: str) -> tuple[slice, slice]:
        """Robot ``name``'s positions and velocities in the flat state."""
        i = self.index[name]
        o, n = int(self.offsets[i]), int(self.sizes[i])
        return slice(o, o + n), slice(self.M + o, self.M + o + n)

    def _notify(self, observers, k: int, t: float, X: np.ndarray, U: np.ndarray) -> None:
        states, torques = {}, {}
        for name in self.graph.robot_names:
            q, v = self._slices(name)
            states[name] = RobotState(X[q].copy(), X[v].copy())
            torques[name] = U[q].copy()
        for observer in observers:
            observer(k, t, states, torques)

    # -- divergence (the reference's messages and robot order) ------------------------------

    def _first_bad_torque(self, U: np.ndarray) -> str | None:
        # The reference checks torques in the order it computed them (tracking: breadth-first).
        for name in self.graph.order if self.tracking else self.graph.robot_names:
            if not np.isfinite(U[self._slices(name)[0]]).all():
                return name
        return None

    def _divergence(self, X: np.ndarray, limit: float | None) -> str:
        # After the reference's integration step the states are in graph.robot_names order.
        for name in self.graph.robot_names:
            q, v = self._slices(name)
            if not (np.isfinite(X[q]).all() and np.isfinite(X[v]).all()):
                return f"non-finite state of robot {name!r}"
            limited = X[q][self.continuous[q] == 0]  # lifted angles of continuous joints are not limited
            if limit is not None and max(np.max(np.abs(limited), initial=0.0), np.max(np.abs(X[v]))) > limit:
                return f"robot {name!r} beyond the state limit {limit:g} (rad, rad/s)"
        return ""

    def _continuous_copy(self) -> Mapping[str, np.ndarray]:
        # each result its own flags (as Robot.continuous hands out copies): one copy, then views of it
        flat = self._continuous_flat.copy()
        if self._continuous_width is not None:  # robots of one joint count: (robots, n), in graph order
            return ViewsByName(flat.reshape(len(self._continuous_slices), self._continuous_width), self._graph_positions)
        return {name: flat[begin:end] for name, begin, end in self._continuous_slices}

    def _result(self, settings, status, reason, times, ref_p, ref_v, records, count, world=None) -> SimulationResult:
        graph = self.graph
        ks = records["k"][:count]
        capacity, M = len(records["k"]), self.M

        def columns(flat: np.ndarray, width: int, names, starts, sizes, keys=None) -> Mapping[str, np.ndarray]:
            # the first `count` rows of columns start .. start + n of the sample-major (capacity, width)
            # recording (the kernel writes each sample's X, U, R as one row): views, no copy
            # (columns of one size side by side: one reshape for all, and the views made on access,
            # as at thousands of robots making them cost more than the recording); `keys`: the
            # mapping's names in their order, each to its place in `names`
            table = flat.reshape(capacity, width)[:count]
            sizes = np.asarray(sizes)
            if len(sizes) and (sizes == sizes[0]).all() and (np.diff(starts) == sizes[0]).all():
                n, at = int(sizes[0]), int(starts[0])
                stacked = table[:, at:at + n * len(sizes)].reshape(count, len(sizes), n).transpose(1, 0, 2)
                return ViewsByName(stacked, keys if keys is not None else dict(zip(names, range(len(names)))))
            views = {name: table[:, int(at):int(at) + int(n)] for name, at, n in zip(names, starts, sizes)}
            return views if keys is None else {name: views[name] for name in keys}

        def by_robot(flat: np.ndarray, width: int, half: int = 0) -> Mapping[str, np.ndarray]:
            # the kernel's robots in depth-first order; the result's in graph.robot_names order
            return columns(flat, width, self.order, half + self.offsets, self.sizes, keys=self._in_graph_order)

        q, v, u = by_robot(records["X"], 2 * M), by_robot(records["X"], 2 * M, M), by_robot(records["U"], M)
        measured_q = measured_v = None
        if records["Y"] is not None:
            measured_q, measured_v = by_robot(records["Y"], 2 * M), by_robot(records["Y"], 2 * M, M)
        residual = columns(records["R"], self.R_size, self._edge_names, self.edge_rows_at, self.edge_dim)
        return SimulationResult.from_recording(
            time=times[ks].copy(),
            q=q,
            v=v,
            u=u,
            residual=residual,
            leader=graph.leader,
            leader_reference=ref_p[ks].copy(),
            leader_velocity_reference=ref_v[ks].copy(),
            lyapunov=None if records["V"] is None else records["V"][:count].copy(),
            continuous=self._continuous_copy(),
            status=status,
            stop_reason=reason,
            settings=run_settings(
                settings, self.controller, "fast", world=world, backend=self.backend, dynamics=self.dynamics_label,
                threads=self.num_threads,
            ),
            measured_q=measured_q,
            measured_v=measured_v,
        )

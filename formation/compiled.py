"""The compiled closed loop: any team of arms and robots that move, joint and task-space edges.

:class:`CompiledFormation` runs :func:`formation.simulation.simulate`'s
sampled-data loop (same laws, zero-order hold, RK4 or semi-implicit Euler
plant, saturation, divergence and Ctrl-C handling, same
:class:`~formation.results.SimulationResult`) in the C++ ``Kernel`` of
``formation/kernel/``, with Pinocchio's RNEA, ABA and frame kinematics compiled into the
loop. :class:`formation.fast.FastFormation` uses it as its ``"native"``
backend; ``tests/test_compiled.py`` and ``tests/test_native.py`` hold its
trajectories equal to the per-robot reference path.

What it covers:

* robots whose joints are all revolute, prismatic (any axis,
  :data:`formation.native.JOINT_KINDS`) or continuous
  (:data:`formation.native.CONTINUOUS_AS_REVOLUTE`: angles in rad, their errors
  wrapped to (−π, π] as on the reference path), each with its own model and joint
  count (a UR5 and two 7-joint Pandas in one loop);
* robots on a planar or free-flyer root (``Robot.from_urdf(root_joint=...)``): their
  configuration (nq) moves on its group by Pinocchio's ``integrate`` (Munthe-Kaas RK4, as
  :func:`formation.configuration_space.rk4_step`), their velocities, torques and Jacobians
  have nv entries, the leader's error is ``difference`` (``formation/kernel/configuration.hpp``);
  their dynamics are generated too (the root's body twist, Pinocchio's Coriolis matrix:
  :mod:`formation.codegen`), the plant step on the group stays the loop's;
* :class:`~formation.constraints.JointSynchronization` edges (equal joint
  counts; between two roots, their relative pose: the kernel's ``root_sync``),
  :class:`~formation.constraints.FramePositionOffset` edges
  (``S (p_i − p_j) − d`` in the world frame, on any frames of the models) and
  :class:`~formation.constraints.FramePoseOffset` edges (``log6(T_d⁻¹ T_j⁻¹ T_i)``,
  six rows, with the exact Jacobian rates of :mod:`formation.log6`) and
  :class:`~formation.constraints.FrameDistance` edges (``|p_i − p_j| − d``, one row);
* exactly :class:`~formation.control.FormationRegulation`,
  :class:`~formation.control.FormationTracking` and
  :class:`~formation.control.DelayedFormationTracking`, with the tracking
  options (damped pseudo-inverse ``pinv_damping``, the null-space posture task
  of redundant followers, singularity warnings).

Other constraints stay on the general path. Each constraint type the loop
computes is handed to it by one entry of :data:`KERNEL_EDGES` (its kind's name,
rows, frames and parameters, as ``formation/kernel/edges/`` reads them).

Layout (what the kernel sees, ``formation/kernel/layout.hpp``): robots in the
graph's depth-first order, robot i's configuration at offset ``oq_i`` and its velocity
at ``o_i`` of the flat state ``X = [q_1 … q_N, q̇_1 … q̇_N]`` (``Mq + M``, ``Mq = Σ nq_i``,
``M = Σ n_i``; ``nq_i = n_i`` for an arm), torques ``U`` (M), residuals ``R``
(``Σ m_e``, edge e's rows at offset ``r_e``). The recording arrays are these, one row
per kept sample.

Sizes a run cannot hold (samples, record strides or sub-steps past the loop's
integers, memory past the machine's) raise
:class:`~formation.errors.SimulationSizeError` before anything is allocated, and
so does an allocation that fails.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import os
import sys
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from . import native
from .configuration_space import root_offset_pose
from .constraints import FrameDistance, FramePoseOffset, FramePositionOffset, JointSynchronization
from .control.base import FormationController, RobotState
from .control.delayed import DelayedFormationTracking
from .control.regulation import FormationRegulation
from .control.tracking import FormationTracking, warn_singularity
from .errors import FastPathUnsupportedError, SimulationSizeError, list_choices
from .imperfections import Imperfections
from .results import SimulationResult, ViewsByName
from .run_errors import RunErrors
from .simulation import (
    Observer, SimulationSettings, check_initial_states, leader_errors_on_group, observer_stride, run_settings,
)

__all__ = ["AUTO_THREADS_MIN_JOINTS", "KERNEL_EDGES", "ROOT_FRAME", "CompiledFormation", "KernelEdge"]

#: ``num_threads="auto"`` uses every core from this many joints in the team, and only while the
#: machine has an idle core (1-minute load average ≤ cores − 1). Below it, or on a busy machine,
#: one thread: each sample has 2-3 parallel sections, and every one waits for the slowest thread;
#: a thread the OS has descheduled for another process costs a time slice each time
#: (benchmarks/bench_threads.py prints the ratio at 50 to 5000 arms).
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

    Without it the OS may keep both threads of a 2-thread run on one core for much of a run (the
    loop then slower than on 1 thread); see formation/kernel/threads.hpp.
    """
    value = os.environ.get("FORMATION_PIN_THREADS", "1").strip()
    if value not in ("0", "1"):
        raise FastPathUnsupportedError(f"FORMATION_PIN_THREADS must be 0 or 1, got {value!r}")
    return value == "1"


#: The name :class:`KernelEdge` gives a robot's root joint frame (joint 1, its own placement): not a frame of the URDF's.
ROOT_FRAME = "<root joint>"

#: Samples per call of the kernel in :meth:`CompiledFormation.run_reduced`: the rows of reference and
#: recording it holds (a few hundred kB for the paper's five arms), and few enough calls that their
#: cost is small next to the samples'.
REDUCED_BLOCK = 4096


@dataclass
class _Run:
    """A started kernel and what it reads and writes (:meth:`CompiledFormation._start`)."""

    kernel: object
    X: np.ndarray
    U: np.ndarray
    times: np.ndarray
    ref_p: np.ndarray
    ref_v: np.ndarray
    records: dict
    world: Imperfections | None
    ref_a: np.ndarray | None = None
    draws: dict | None = None  # the imperfect world's draws, as the kernel was started with them
    samples: int = 0
    needed: int = 0  # bytes (CompiledFormation._run_sizes)


@dataclass(frozen=True)
class KernelEdge:
    """One edge as the kernel takes it (``formation/kernel/edges/``).

    Attributes:
        kind: the kernel's name of its kind (``formation/kernel/edges/registry.hpp``).
        rows: m, its residual's rows.
        parameters: (count,) the kind's own, in the layout its file documents.
        frames: the frames at robots i and j, for kinds on frames (None: joint space; :data:`ROOT_FRAME`: the root joint's own).
        wrap: (m,) rows that are angles of continuous joints (joint space only), or None.
    """

    kind: str
    rows: int
    parameters: np.ndarray
    frames: tuple[str, str] | None = None
    wrap: np.ndarray | None = None


def _joint_sync(constraint: JointSynchronization, robot_i, robot_j) -> KernelEdge:
    if robot_i.n != robot_j.n:  # the graph refuses these too; the kernel needs it
        raise FastPathUnsupportedError("it synchronises robots of different joint counts")
    m = robot_i.n
    if robot_i.root is not None:  # (the constraint's check: both on the same kind of root)
        root = robot_i.root
        offset = np.broadcast_to(np.asarray(constraint.offset, dtype=float), (m,))
        desired_inverse = root_offset_pose(root.kind, offset[:root.nv]).inverse()
        parameters = np.concatenate([desired_inverse.homogeneous.ravel(), [root.nv, root.nq], offset[root.nv:]])
        return KernelEdge("root_sync", m, parameters, frames=(ROOT_FRAME, ROOT_FRAME),
                          wrap=constraint.wrapped_rows(robot_i, robot_j))
    return KernelEdge("joint_sync", m, np.broadcast_to(np.asarray(constraint.offset, dtype=float), (m,)),
                      wrap=constraint.wrapped_rows(robot_i, robot_j))


def _frame_position(constraint: FramePositionOffset, robot_i, robot_j) -> KernelEdge:
    axes = np.array(["xyz".index(axis) for axis in constraint.axes], dtype=float)
    return KernelEdge("frame_position", len(axes), np.concatenate([axes, np.asarray(constraint.offset, dtype=float)]),
                      frames=(constraint.frame_i, constraint.frame_j))


def _frame_pose(constraint: FramePoseOffset, robot_i, robot_j) -> KernelEdge:
    return KernelEdge("frame_pose", 6, np.asarray(constraint.desired_inverse.homogeneous, dtype=float).ravel(),
                      frames=(constraint.frame_i, constraint.frame_j))


def _distance(constraint: FrameDistance, robot_i, robot_j) -> KernelEdge:
    return KernelEdge("distance", 1, np.array([constraint.distance]), frames=(constraint.frame_i, constraint.frame_j))


#: The constraint types the compiled loop computes, each with what hands one of its edges to the
#: kernel: ``(constraint, robot_i, robot_j) -> KernelEdge``. A new kind: its function here, and its
#: file and line on the kernel side (``formation/kernel/edges/``).
KERNEL_EDGES = {
    JointSynchronization: _joint_sync, FramePositionOffset: _frame_position, FramePoseOffset: _frame_pose,
    FrameDistance: _distance,
}

_SUPPORTED_CONTROLLERS = (FormationRegulation, FormationTracking, DelayedFormationTracking)
#: The kernel's integers: sample indices and record strides are int64, sub-steps an int.
_INT64, _INT = 2**63 - 1, 2**31 - 1


def _physical_memory() -> int | None:
    """Bytes of memory the machine has (None where it does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):  # pragma: no cover - not POSIX
        return None


def _gib(count: int) -> str:
    return f"{count / 2**30:.3g} GiB"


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
        self._layouts: dict = {}  # a layout's (starts, sizes) as bytes -> _side_by_side's answer
        graph = controller.graph
        self.graph = graph
        self.tracking = controller.propagates_reference
        self.delayed = controller.message_delay > 0
        # depth-first (parents first, each subtree contiguous): each thread's consecutive share of
        # the robots is whole subtrees but for a few, so little of a sample's data crosses between
        # the cores (breadth-first, an equal split cuts most of a large tree's edges)
        order = graph.depth_first_order
        self.order = order
        self.index = {name: k for k, name in enumerate(order)}
        self._in_graph_order = {name: self.index[name] for name in graph.robot_names}  # (the results' key order)
        N = len(order)

        # -- robots: joint counts, offsets into the flat state, compiled models ----------
        robots = [graph.robots[name] for name in order]
        #: per robot: velocity coordinates n_i, and their offsets in the v half of X, in U and the sums
        self.sizes = np.array([robot.n for robot in robots], dtype=np.intp)
        self._sizes_list = self.sizes.tolist()
        self.offsets = np.concatenate(([0], np.cumsum(self.sizes)[:-1])).astype(np.intp)
        self.M = int(self.sizes.sum())
        #: per robot: configuration coordinates nq_i (n_i but for a root), and their offsets in the q half of X
        self.q_sizes = np.array([robot.nq for robot in robots], dtype=np.intp)
        self._q_sizes_list = self.q_sizes.tolist()
        self.q_offsets = np.concatenate(([0], np.cumsum(self.q_sizes)[:-1])).astype(np.intp)
        self.Mq = int(self.q_sizes.sum())
        self._neutral = [None if robot.root is None else robot.neutral() for robot in robots]
        self._rooted = any(neutral is not None for neutral in self._neutral)
        self.num_threads = _threads(num_threads, self.M)
        #: per coordinate of the flat state's q half (Mq): 1 for a continuous joint (angle errors wrapped)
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

        # -- edges: each handed over by its KERNEL_EDGES entry -------------------------------
        E = len(graph.edges)
        self.edge_i = np.array([self.index[edge.i] for edge in graph.edges], dtype=np.int64)
        self.edge_j = np.array([self.index[edge.j] for edge in graph.edges], dtype=np.int64)
        edges = [self._kernel_edge(k, edge) for k, edge in enumerate(graph.edges)]
        frame_ids = np.full((2, E), -1, dtype=np.int64)
        for k, edge in enumerate(edges):
            if edge.frames is not None:
                frame_ids[0, k] = self._frame(int(self.edge_i[k]), edge.frames[0])
                frame_ids[1, k] = self._frame(int(self.edge_j[k]), edge.frames[1])
        #: per robot (the kernel's depth-first order): whether its dynamics and frames run generated code
        #: (formation.codegen) or Pinocchio's generic algorithms, and why not
        self.generated, self.codegen_notes = self._generate(robots)
        self.edge_dim = np.array([edge.rows for edge in edges], dtype=np.int64)
        self.edge_rows_at = np.concatenate(([0], np.cumsum(self.edge_dim)[:-1])).astype(np.intp)
        self.R_size = int(self.edge_dim.sum())

        def flat(arrays, dtype) -> np.ndarray:
            return np.concatenate([np.asarray(a, dtype=dtype).ravel() for a in arrays]) if arrays else np.zeros(0, dtype)

        self._edges = native.options(
            "EdgesOptions",
            kinds=[edge.kind for edge in edges],
            i=self.edge_i,
            j=self.edge_j,
            rows=self.edge_dim,
            frame_i=frame_ids[0].copy(),
            frame_j=frame_ids[1].copy(),
            gains=flat([np.asarray(graph.edge_gain(k), dtype=float).reshape(edge.rows, edge.rows)
                        for k, edge in enumerate(edges)], float),
            parameters=flat([edge.parameters for edge in edges], float),
            parameter_counts=np.array([np.size(edge.parameters) for edge in edges], dtype=np.int64),
            wrap=flat([np.zeros(edge.rows) if edge.wrap is None else edge.wrap for edge in edges], np.int64),
        )

        # -- robots, gains and limits, the law ------------------------------------------------
        self.damping = np.concatenate([np.asarray(controller.damping[name], dtype=float).ravel() for name in order])
        self.effort_limit = np.concatenate([np.asarray(robot.model.effortLimit, dtype=float) for robot in robots])
        self._robots = native.options(
            "RobotsOptions",
            models=self._dynamics,
            base_rotation=np.array([robot.base_placement.rotation for robot in robots]).reshape(N, 3, 3),
            base_translation=np.array([robot.base_placement.translation for robot in robots]).reshape(N, 3),
            continuous=self.continuous,
            damping=self.damping,
            inertia_damping=np.array([controller.inertia_damping[name] for name in order], dtype=float),
            effort_limit=self.effort_limit,
        )
        if self.tracking:
            incidences = [graph.parent_incidence(name) for name in order[1:]]
            self.parent = np.array([self.index[incidence.other] for incidence in incidences], dtype=np.int64)
            self.parent_edge = np.array([incidence.edge for incidence in incidences], dtype=np.int64)
            self._law = native.options(
                "LawOptions",
                tracking=True,
                delayed=self.delayed,
                lam=np.asarray(controller.lam, dtype=float),
                beta=np.array([controller.beta[name] for name in order], dtype=float),
                epsilon=np.array([controller.epsilon[name] for name in order], dtype=float),
                parent=self.parent,
                parent_edge=self.parent_edge,
                pinv_damping=float(controller.pinv_damping),
                posture_gain=float(controller.posture_gain),
                postures=np.concatenate([controller.postures[name] for name in order]).astype(float),
                singularity_threshold=float(controller.singularity_threshold),
                singularity_damping=float(controller.singularity_damping),
            )
        else:
            self._law = native.options("LawOptions", tracking=False,
                                       leader_stiffness=np.asarray(controller.leader_stiffness, dtype=float))

    def _kernel_edge(self, k: int, edge) -> KernelEdge:
        """Edge ``k`` as the kernel takes it (:data:`KERNEL_EDGES`)."""
        constraint = edge.constraint
        hand_over = KERNEL_EDGES.get(type(constraint))
        if hand_over is None:
            raise FastPathUnsupportedError(
                f"edge {k} ({edge.name!r}) is a {type(constraint).__name__} ({constraint.kind!r}); the "
                f"compiled loop supports {list_choices(c.kind for c in KERNEL_EDGES)} edges: use "
                "formation.simulation.simulate"
            )
        try:
            return hand_over(constraint, self.graph.robots[edge.i], self.graph.robots[edge.j])
        except FastPathUnsupportedError as error:
            raise FastPathUnsupportedError(f"edge {k} ({edge.name!r}): {error}") from None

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
            if name == ROOT_FRAME:
                parent, where = 1, pin.SE3.Identity()
            else:
                frame = robot.model.frames[robot.frame_id(name)]
                parent, where = int(frame.parentJoint), pin.SE3(frame.placement)
            self._frames[key] = compiled.add_frame(parent, where.homogeneous)
            self._frame_list.setdefault(id(compiled), []).append((parent, where))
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
        run = self._start(settings, initial, imperfections)
        start = time.perf_counter()
        status, reason = self._loop(run.kernel, settings, tuple(observers), run.X, run.U)
        #: seconds of the last run spent in the sample loop itself (the C++ kernel, and the
        #: observers' calls): what threads and generated code speed up (benchmarks/)
        self.loop_seconds = time.perf_counter() - start
        return self._result(settings, status, reason, run.times, run.ref_p, run.ref_v, run.records, run.kernel.count,
                            run.world)

    def run_reduced(
        self,
        settings: SimulationSettings,
        initial: Mapping[str, RobotState] | None = None,
        imperfections: Imperfections | None = None,
        *,
        final_window: float,
        block: int = REDUCED_BLOCK,
    ) -> tuple[SimulationResult, RunErrors]:
        """:meth:`run`, keeping no time series: ``(a result of the run's last samples, the run's errors)``.

        See :func:`formation.reduced_runs.run_reduced`: the same samples bit
        for bit, reduced to the summary's errors over a final window of
        ``final_window`` s as they come, in memory that does not grow with
        the run's duration.
        """
        from .reduced_runs import run_reduced

        return run_reduced(self, settings, initial, imperfections, final_window=final_window, block=block)

    def run_reduced_many(
        self,
        settings: SimulationSettings,
        initials: Sequence[Mapping[str, RobotState]],
        imperfections: Imperfections | None = None,
        *,
        final_window: float,
        block: int = REDUCED_BLOCK,
    ) -> list[tuple[SimulationResult, RunErrors]]:
        """:meth:`run_reduced` of each of ``initials`` (other starts of this team), side by side in one call of the
        loop per block (:func:`formation.reduced_runs.run_reduced_many`); each the same as alone, bit for bit."""
        from .reduced_runs import run_reduced_many

        return run_reduced_many(self, settings, initials, imperfections, final_window=final_window, block=block)

    def _reference_rows(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The leader's reference at ``times``, as the kernel reads it (float64, C-contiguous)."""
        return tuple(np.ascontiguousarray(x, dtype=float) for x in self.controller.reference.sample_many(times))

    def _start(self, settings: SimulationSettings, initial, imperfections, block: int | None = None, *,
               final_window: float | None = None, team: _Run | None = None) -> _Run:
        """A started kernel for a run of ``settings``: its reference and recording for all its samples, or for the
        first ``block`` of them (:meth:`run_reduced`); with ``final_window``, reduced in the kernel (one row of
        recording); with ``team``, another run of that one's settings and world: its kernel's sibling, its
        reference and draws."""
        M = self.M
        X = self._rest_state() if initial is None else self._initial_state(initial)
        if team is None:
            world = imperfections.effective(self.controller) if imperfections is not None else None
            samples, needed = self._run_sizes(settings, world, block)
        else:
            world, samples, needed = team.world, team.samples, team.needed
        held = samples + 1 if block is None else min(block, samples + 1)
        try:
            if team is None:
                times = np.arange(held) * settings.control_period  # t_k = k Δt, as the reference
                ref_p, ref_v, ref_a = self._reference_rows(times)
            else:
                times, ref_p, ref_v, ref_a = team.times, team.ref_p, team.ref_v, team.ref_a
            capacity = 1 if final_window is not None else (held - 1) // settings.record_every + 1
            # sample-major rows (formation/kernel/records.hpp): the result's per-robot arrays are views of
            # their columns. One block from the pool, which keeps a finished run's block for the next one
            # (formation.native.record_pool: fresh pages would fault in the loop, one at a time).
            state = self.Mq + M
            shapes = {"k": ((capacity,), np.int64), "X": ((capacity * state,), float), "U": ((capacity * M,), float),
                      "R": ((capacity * self.R_size,), float)}
            if not self.tracking:
                shapes["V"] = ((capacity,), float)
            if world is not None and world.sensing is not None:
                shapes["Y"] = ((capacity * state,), float)
            records = {"V": None, "Y": None} | native.record_arrays(shapes, threads=self.num_threads)
            if team is None:
                plant, world_options, draws = self._world(settings, world, samples + 1)
                kernel = native.kernel(native.options("TeamOptions", robots=self._robots, edges=self._edges,
                                                      law=self._law, plant=plant, world=world_options))
                #: the last run's plant steps: (lane calls of four robots, robots stepped alone) per sample
                self.plant_lane_plan = tuple(kernel.plant_lane_plan())
            else:
                draws, kernel = team.draws, team.kernel.sibling()
            U, R = np.zeros(M), np.zeros(self.R_size)
            kernel.start(native.options(
                "RunOptions",
                X=X, U=U, R=R,
                ref_p=ref_p, ref_v=ref_v, ref_a=ref_a,
                rows=samples + 1,
                rec_k=records["k"], rec_X=records["X"], rec_U=records["U"], rec_R=records["R"],
                rec_V=records["V"] if records["V"] is not None else np.empty(0),
                rec_Y=records["Y"] if records["Y"] is not None else np.empty(0),
                record_every=settings.record_every,
                final_window=-1.0 if final_window is None else float(final_window),
                control_period=float(settings.control_period),
                threads=self.num_threads,
                pin_threads=_pin_threads() if self.num_threads > 1 else True,
                **draws,
            ))
        except native.size_errors() as error:
            raise SimulationSizeError(
                f"simulation: the run's {samples + 1} samples could not be allocated ({error or type(error).__name__}; "
                f"it needs about {_gib(needed)})"
            ) from None
        return _Run(kernel, X, U, times, ref_p, ref_v, records, world, ref_a, draws, samples, needed)

    def _run_sizes(self, settings: SimulationSettings, world: Imperfections | None,
                   block: int | None = None) -> tuple[int, int]:
        """The run's samples and the bytes it allocates (holding ``block`` samples' reference and records at a time,
        or all), checked against what the loop holds.

        Raises:
            SimulationSizeError: samples, the record stride or the sub-steps past the loop's integers
                (int64, int64, int), or more memory than the machine has.
        """
        try:
            samples, substeps = settings.samples, settings.substeps
        except (OverflowError, ValueError):  # (a duration or a ratio of steps that is no finite number)
            raise SimulationSizeError(
                f"simulation: duration {settings.duration!r} s at a control period of {settings.control_period!r} s "
                "is more samples than the loop can count"
            ) from None
        for name, value, limit in (("samples (duration / control_period)", samples + 1, _INT64),
                                   ("record_every", settings.record_every, _INT64),
                                   ("sub-steps (control_period / integration_step)", substeps, _INT)):
            if value > limit:
                raise SimulationSizeError(f"simulation: {name} {value} is past the loop's integers (at most {limit})")
        rows, M, E = samples + 1, self.M, len(self.graph.edges)
        held = rows if block is None else min(block, rows)
        state = self.Mq + M
        capacity = (held - 1) // settings.record_every + 1
        sensing = world is not None and world.sensing is not None
        network = world.network if world is not None else None
        # doubles: the time axis, the leader's reference, the recording, and the rings of the delays
        doubles = held + held * (int(self.q_sizes[0]) + 2 * int(self.sizes[0]))
        doubles += capacity * (1 + state + M + self.R_size + (0 if self.tracking else 1) + (state if sensing else 0))
        if self.tracking:
            delays = network.message_delays if network is not None else [self.controller.message_delay]
            doubles += (min(int(max(delays, default=0)), rows - 1) + 1) * 2 * M
        if network is not None:
            doubles += 3 * rows * E * 9 // 8  # the loss draws (bool, then int64)
            if network.networked_states:
                doubles += (min(int(max(network.state_delays, default=0)), rows - 1) + 1) * state
        if sensing:
            doubles += 4 * rows * M  # the noise draws, per robot and side by side
        needed = 8 * doubles
        memory = _physical_memory()
        if memory is not None and needed > memory:
            raise SimulationSizeError(
                f"simulation: {rows} samples of {len(self.order)} robots, recording every {settings.record_every}, "
                f"need about {_gib(needed)}, more than the {_gib(memory)} of memory"
            )
        return samples, needed

    def _world(self, settings: SimulationSettings, world: Imperfections | None, rows: int):
        """The kernel's plant and world options of ``world`` (None: the ideal one), and this run's draws."""
        plant = native.options(
            "PlantOptions",
            control_period=float(settings.control_period),
            step=float(settings.step),
            substeps=int(settings.substeps),
            rk4=settings.integrator == "rk4",
            saturate=bool(settings.saturate_torques),
            state_limit=-1.0 if settings.state_limit is None else float(settings.state_limit),
            lanes=self.lanes,
        )
        world_options, draws = native.options("WorldOptions"), {}
        if world is None:
            return plant, world_options, draws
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
        if world.model_errors:
            plant.models = plants
        if viscous.any() or coulomb.any():
            plant.viscous, plant.coulomb = viscous, coulomb
        network, sensing = world.network, world.sensing
        E = len(graph.edges)
        if network is not None:
            message_delay, state_delay = network.message_delays, network.state_delays
        else:
            message_delay = np.full(E, self.controller.message_delay if self.tracking else 0, dtype=np.int64)
            state_delay = np.zeros(E, dtype=np.int64)
        world_options.message_delay = np.asarray(message_delay, dtype=np.int64)
        world_options.state_delay = np.asarray(state_delay, dtype=np.int64)
        world_options.networked = network is not None and network.networked_states
        world_options.sensing = sensing is not None
        if sensing is not None:  # per coordinate of q (a root's: 0, as sensing.py quantises the joints only)
            resolution = np.zeros(self.Mq)
            for i, name in enumerate(order):
                sensor = sensing.sensors.get(name)
                if sensor is not None:
                    root = graph.robots[name].root
                    at, end = int(self.q_offsets[i]), int(self.q_offsets[i] + self.q_sizes[i])
                    if root is None:
                        resolution[at:end] = sensor.q_resolution
                    else:
                        resolution[at + root.nq:end] = sensor.q_resolution[root.nv:]
            world_options.q_resolution = resolution
        if network is not None:
            lost = network.draw(rows)
            draws["message_lost"] = np.ascontiguousarray(lost.message_lost, dtype=np.int64)
            draws["state_lost"] = np.ascontiguousarray(lost.state_lost, dtype=np.int64)
        if sensing is not None:
            sizes = {name: robot.n for name, robot in graph.robots.items()}
            noise = sensing.draw(graph.robot_names, sizes, rows)
            draws["noise_q"] = np.ascontiguousarray(np.concatenate([noise[name].q for name in order], axis=1))
            draws["noise_v"] = np.ascontiguousarray(np.concatenate([noise[name].v for name in order], axis=1))
        return plant, world_options, draws

    def _loop(self, kernel, settings, observers, X, U) -> tuple[str, str]:
        """The sample loop in C++: whole, or a stride of samples per call when observers must be told."""
        samples, dt = settings.samples, settings.control_period
        # Observers are told at samples 0, stride, 2 stride, … and the last one (see observer_stride).
        stride = observer_stride(observers, dt) if observers else samples + 1
        k, end = 0, 1
        try:
            while True:
                status, last = kernel.run(k, end, k > 0)
                stopped = self._stopped(kernel, settings, status, last)
                if stopped is not None:
                    return stopped
                if observers:
                    self._notify(observers, last, last * dt, X, U)
                if end == samples + 1:
                    return "completed", ""
                k, end = end, min(end + stride, samples + 1)
        except KeyboardInterrupt:
            self._warn_singularities(kernel)
            return "interrupted", "interrupted by the user (SIGINT)"

    def _stopped(self, kernel, settings, status: int, last: int) -> tuple[str, str] | None:
        """After a call of the kernel that returned ``(status, last)``: its warnings, and ``(status, reason)`` if the
        run diverged (None: it goes on)."""
        self._warn_singularities(kernel)
        dt = settings.control_period
        if status == native.STATUS_BAD_STATE:  # (last − 1) Δt + Δt: the time as the other loops print it
            t = (last - 1) * dt + dt
            return "diverged", f"{self._divergence(kernel, settings.state_limit)} at t = {t:.6g} s"
        if status == native.STATUS_BAD_TORQUE:
            robot = self._first(kernel.torque_faults(), self.graph.order if self.tracking else self.graph.robot_names)
            return "diverged", f"non-finite torque of robot {robot!r} at t = {last * dt:.6g} s"
        return None

    def _warn_singularities(self, kernel) -> None:
        """The reference's :class:`~formation.errors.SingularityWarning`, once per robot and controller."""
        for i, _k, sigma in kernel.take_singularities():
            warn_singularity(self.controller, self.order[i], sigma)

    def _initial_state(self, initial: Mapping[str, RobotState]) -> np.ndarray:
        """The flat state X = (q, q̇) of the kernel's robot order, from the states by name."""
        def pack(states):
            q = [np.asarray(states[name].q, dtype=float) for name in self.order]
            v = [np.asarray(states[name].v, dtype=float) for name in self.order]
            n, nq = self._sizes_list, self._q_sizes_list
            if any(x.shape != (k,) for x, k in zip(q, nq)) or any(x.shape != (k,) for x, k in zip(v, n)):
                return None
            return np.concatenate(q + v) if self.M else np.zeros(0)

        if self._rooted:  # a root's rotation (a unit quaternion, (cos θ, sin θ)) checked as the reference does
            return pack(check_initial_states(self.graph, initial))
        try:  # (at thousands of robots the checks of check_initial_states cost more than the loop)
            X = pack(initial)
        except (KeyError, TypeError, ValueError, AttributeError):
            X = None
        # else the error that names the robot (check_initial_states raises it)
        return X if X is not None else pack(check_initial_states(self.graph, initial))

    def _rest_state(self) -> np.ndarray:
        """Every robot at rest at its neutral configuration (the reference's start without initial states)."""
        q = [np.zeros(n) if neutral is None else neutral for n, neutral in zip(self._sizes_list, self._neutral)]
        return np.concatenate(q + [np.zeros(self.M)]) if self.M else np.zeros(0)

    def _slices(self, name: str) -> tuple[slice, slice, slice]:
        """Robot ``name``'s positions and velocities in the flat state, and its torques in U."""
        i = self.index[name]
        o, n = int(self.offsets[i]), int(self.sizes[i])
        oq, nq = int(self.q_offsets[i]), int(self.q_sizes[i])
        return slice(oq, oq + nq), slice(self.Mq + o, self.Mq + o + n), slice(o, o + n)

    def _notify(self, observers, k: int, t: float, X: np.ndarray, U: np.ndarray) -> None:
        states, torques = {}, {}
        for name in self.graph.robot_names:
            q, v, u = self._slices(name)
            states[name] = RobotState(X[q].copy(), X[v].copy())
            torques[name] = U[u].copy()
        for observer in observers:
            observer(k, t, states, torques)

    # -- divergence: the kernel's checks, the reference's messages and robot order ------------

    def _first(self, faults, names) -> str | None:
        """The first robot of ``names`` whose entry of ``faults`` (per robot, the kernel's order) is set."""
        return next((name for name in names if faults[self.index[name]]), None)

    def _divergence(self, kernel, limit: float | None) -> str:
        # after the reference's integration step the states are checked in graph.robot_names order
        faults = kernel.state_faults()
        name = self._first(faults, self.graph.robot_names)
        if name is None:
            return ""
        if faults[self.index[name]] == native.STATE_NON_FINITE:
            return f"non-finite state of robot {name!r}"
        return f"robot {name!r} beyond the state limit {limit:g} (rad, rad/s)"

    def _continuous_copy(self) -> Mapping[str, np.ndarray]:
        # each result its own flags (as Robot.continuous hands out copies): one copy, then views of it
        flat = self._continuous_flat.copy()
        if self._continuous_width is not None:  # robots of one joint count: (robots, n), in graph order
            return ViewsByName(flat.reshape(len(self._continuous_slices), self._continuous_width), self._graph_positions)
        return {name: flat[begin:end] for name, begin, end in self._continuous_slices}

    def _side_by_side(self, starts, sizes) -> tuple[int, int] | None:
        """``(n, first column)`` where columns of one size ``n`` follow one another, else None: worked out once per
        layout (``starts``, ``sizes``: its integer arrays), not at each result of a study's runs."""
        starts, sizes = np.asarray(starts), np.asarray(sizes)
        key = (starts.tobytes(), sizes.tobytes())
        if key not in self._layouts:
            same = bool(len(sizes)) and bool((sizes == sizes[0]).all()) and bool((np.diff(starts) == sizes[0]).all())
            self._layouts[key] = (int(sizes[0]), int(starts[0])) if same else None
        return self._layouts[key]

    def _result(self, settings, status, reason, times, ref_p, ref_v, records, count, world=None,
                first: int = 0) -> SimulationResult:
        """The result of the recording's first ``count`` rows; ``times`` and the reference's rows from sample ``first``."""
        graph = self.graph
        ks = records["k"][:count]
        at = ks - first if first else ks
        capacity, M = len(records["k"]), self.M

        def columns(flat: np.ndarray, width: int, names, starts, sizes, keys=None) -> Mapping[str, np.ndarray]:
            # the first `count` rows of columns start .. start + n of the sample-major (capacity, width)
            # recording (the kernel writes each sample's X, U, R as one row): views, no copy
            # (columns of one size side by side: one reshape for all, and the views made on access,
            # as at thousands of robots making them cost more than the recording); `keys`: the
            # mapping's names in their order, each to its place in `names`
            table = flat.reshape(capacity, width)[:count]
            side_by_side = self._side_by_side(starts, sizes)
            if side_by_side is not None:
                n, at = side_by_side
                stacked = table[:, at:at + n * len(sizes)].reshape(count, len(sizes), n).transpose(1, 0, 2)
                return ViewsByName(stacked, keys if keys is not None else dict(zip(names, range(len(names)))))
            views = {name: table[:, int(at):int(at) + int(n)] for name, at, n in zip(names, starts, sizes)}
            return views if keys is None else {name: views[name] for name in keys}

        def by_robot(flat: np.ndarray, width: int, half: int = 0, configurations: bool = False) -> Mapping[str, np.ndarray]:
            # the kernel's robots in depth-first order; the result's in graph.robot_names order
            starts, sizes = (self.q_offsets, self.q_sizes) if configurations else (half + self.offsets, self.sizes)
            return columns(flat, width, self.order, starts, sizes, keys=self._in_graph_order)

        state = self.Mq + M
        q, v = by_robot(records["X"], state, configurations=True), by_robot(records["X"], state, self.Mq)
        u = by_robot(records["U"], M)
        measured_q = measured_v = None
        if records["Y"] is not None:
            measured_q, measured_v = by_robot(records["Y"], state, configurations=True), by_robot(records["Y"], state, self.Mq)
        residual = columns(records["R"], self.R_size, self._edge_names, self.edge_rows_at, self.edge_dim)
        result = SimulationResult.from_recording(
            time=times[at].copy(),
            q=q,
            v=v,
            u=u,
            residual=residual,
            leader=graph.leader,
            leader_reference=ref_p[at].copy(),
            leader_velocity_reference=ref_v[at].copy(),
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
        return leader_errors_on_group(result, graph.robots[graph.leader])

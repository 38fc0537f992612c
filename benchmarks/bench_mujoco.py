"""formation's compiled path against MuJoCo running the same law, and the closed-form floor, in one run.

For N = 5, 500, 5000 of the paper's 2-DOF planar arms (``robots/planar_2dof.urdf``:
the same link lengths, masses and inertias) in a random tree of joint
synchronisation edges (``bench_formation.tree_graph``), delayed reference
propagation (eq. 46) with the paper's gains (``formation.paper.SECTION6_GAINS``),
torques saturated, 1 kHz, prints µs per robot-step of:

* formation, compiled loop (``formation.compiled.CompiledFormation``), RK4 and
  semi-implicit Euler;
* MuJoCo: **one model holding all N arms** (no geoms, no contacts), the same
  computed-reference law vectorised in NumPy over the arms, between
  ``mj_step1`` and ``mj_step2`` (the split step can only integrate with
  Euler, which for a model without damping is semi-implicit Euler). What the
  law needs of the dynamics comes from MuJoCo: ``H q̈_r`` from ``mj_mulM``, and
  ``C(q, q̇) q̇_r + G`` as MuJoCo's bias ``qfrc_bias = C q̇ + G`` plus
  ``C (q̇_r − q̇)``, the one term MuJoCo does not expose, in closed form for
  the two-link arm (``h = m2 l1 r2 sin q2``);
* the floor: closed-form two-link dynamics and the same law and integrator
  compiled with numba (a benchmark-only dependency; the row is skipped with a
  line saying so when numba is missing);

then the ratios (formation RK4 / MuJoCo, semi-implicit
Euler / MuJoCo, formation / floor), and the machine load
(``/proc/loadavg``) before and after. Sanity checks printed first: MuJoCo's
mass matrix and bias against Pinocchio's at a random state, and at N = 5
the largest joint-angle gap between MuJoCo's run and formation's
semi-implicit Euler run (the same law and integrator on the same dynamics).

Run:  pip install -e '.[bench]'; python benchmarks/bench_mujoco.py [--sizes 5 500 5000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_formation import tree_graph  # noqa: E402  (the same random trees)

from formation.compiled import CompiledFormation  # noqa: E402
from formation.control import DelayedFormationTracking  # noqa: E402
from formation.paper import SECTION6_GAINS  # noqa: E402
from formation.reference import SinusoidReference  # noqa: E402
from formation.simulation import SimulationSettings  # noqa: E402

#: simulated seconds per size (1 kHz)
DURATIONS = {5: 10.0, 500: 0.5, 5000: 0.2}
DT = 1e-3
# robots/planar_2dof.urdf
L1, R1, M1, I1 = 0.40, 0.20, 2.0, 0.027083333333
R2, M2, I2 = 0.15, 1.2, 0.00925
G0 = 9.81
EFFORT = np.array([40.0, 20.0])


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


# -- MuJoCo ----------------------------------------------------------------------------


def mujoco_xml(count: int, spacing: float = 0.5) -> str:
    """One MJCF model holding ``count`` arms at y = spacing·k, joints about −y like the URDF, no geoms."""
    arms = []
    for k in range(count):
        arms.append(
            f'<body name="a{k}_link1" pos="0 {spacing * k} 0">'
            f'<joint name="a{k}_shoulder" type="hinge" axis="0 -1 0"/>'
            f'<inertial pos="{R1} 0 0" mass="{M1}" diaginertia="0.000833333333 {I1} {I1}"/>'
            f'<body name="a{k}_link2" pos="{L1} 0 0">'
            f'<joint name="a{k}_elbow" type="hinge" axis="0 -1 0"/>'
            f'<inertial pos="{R2} 0 0" mass="{M2}" diaginertia="0.0005 {I2} {I2}"/>'
            "</body></body>"
        )
    return (
        '<mujoco model="arms"><compiler angle="radian"/>'
        f'<option timestep="{DT}" gravity="0 0 -{G0}" integrator="Euler"><flag contact="disable" constraint="disable"/></option>'
        "<worldbody>" + "".join(arms) + "</worldbody></mujoco>"
    )


@dataclasses.dataclass
class Law:
    """The delayed tracking law's gains and the tree, as arrays over the arms (index = robot name)."""

    parent: np.ndarray  # (N,), -1 for the leader
    edge_a: np.ndarray  # edges' i
    edge_b: np.ndarray  # edges' j
    count: int

    @classmethod
    def of(cls, graph) -> "Law":
        names = [str(k) for k in range(len(graph.robot_names))]
        index = {name: k for k, name in enumerate(names)}
        parent = np.full(len(names), -1, dtype=np.int64)
        for name in names:
            p = graph.parent(name) if hasattr(graph, "parent") else None
            if p is not None:
                parent[index[name]] = index[p]
        a = np.array([index[e.i] for e in graph.edges], dtype=np.int64)
        b = np.array([index[e.j] for e in graph.edges], dtype=np.int64)
        return cls(parent, a, b, len(names))


def neighbour_sum(law: Law, x: np.ndarray) -> np.ndarray:
    """Σ over each arm's edges of (x_i − x_j) (= J_iᵀ Δf_i for synchronisation), (N, 2)."""
    d = x[law.edge_a] - x[law.edge_b]
    out = np.empty_like(x)
    for c in range(x.shape[1]):
        out[:, c] = np.bincount(law.edge_a, weights=d[:, c], minlength=law.count) - np.bincount(
            law.edge_b, weights=d[:, c], minlength=law.count
        )
    return out


def run_mujoco(count: int, steps: int, law: Law, ref_p, ref_v, ref_a, q0: np.ndarray):
    """The law on one MuJoCo model of ``count`` arms for ``steps`` samples; (wall s, q trajectory (steps+1, N, 2))."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(mujoco_xml(count))
    data = mujoco.MjData(model)
    data.qpos[:] = q0.ravel()
    B, lam, beta, eps, K = (SECTION6_GAINS[k] for k in ("damping", "lam", "beta", "epsilon", "edge_gain"))
    followers = np.flatnonzero(law.parent >= 0)
    parents = law.parent[followers]
    leader = int(np.flatnonzero(law.parent < 0)[0])
    prev_vp = prev_ap = None
    Ma = np.empty(2 * count)
    trajectory = np.empty((steps + 1, count, 2))
    trajectory[0] = q0
    start = time.perf_counter()
    for k in range(steps):
        mujoco.mj_step1(model, data)
        q = data.qpos.reshape(count, 2)
        v = data.qvel.reshape(count, 2)
        vp = np.empty((count, 2))
        ap = np.empty((count, 2))
        vp[leader] = ref_v[k] - lam * (q[leader] - ref_p[k])  # eq. 28
        ap[leader] = ref_a[k] - lam * (v[leader] - ref_v[k])
        src_v, src_a = (vp, ap) if prev_vp is None else (prev_vp, prev_ap)  # eq. 46: the parent's last message
        if prev_vp is None:  # the first sample: every message in tree order (the buffer's seed)
            for i in np.argsort(_depth(law)):
                p = law.parent[i]
                if p >= 0:
                    vp[i] = vp[p] - eps * (q[i] - q[p])
                    ap[i] = ap[p] - eps * (v[i] - v[p])
        else:
            vp[followers] = src_v[parents] - eps * (q[followers] - q[parents])
            ap[followers] = src_a[parents] - eps * (v[followers] - v[parents])
        direction = neighbour_sum(law, q)
        vr = vp - beta * direction  # eqs. 29, 33
        ar = ap - beta * neighbour_sum(law, v)
        mujoco.mj_mulM(model, data, Ma, ar.ravel())
        # C(q, q̇) q̇_r + G = qfrc_bias + C (q̇_r − q̇); two-link C = h [[−q̇2, −(q̇1 + q̇2)], [q̇1, 0]]
        h = M2 * L1 * R2 * np.sin(q[:, 1])
        w = vr - v
        correction = np.stack([h * (-v[:, 1] * w[:, 0] - (v[:, 0] + v[:, 1]) * w[:, 1]), h * v[:, 0] * w[:, 0]], axis=1)
        u = data.qfrc_bias.reshape(count, 2) + Ma.reshape(count, 2) + correction - B * (v - vr) - K * direction
        np.clip(u, -EFFORT, EFFORT, out=u)
        data.qfrc_applied[:] = u.ravel()
        mujoco.mj_step2(model, data)
        prev_vp, prev_ap = vp, ap
        trajectory[k + 1] = data.qpos.reshape(count, 2)
    return time.perf_counter() - start, trajectory


def _depth(law: Law) -> np.ndarray:
    depth = np.zeros(law.count, dtype=np.int64)
    for i in range(law.count):
        j = i
        while law.parent[j] >= 0:
            depth[i] += 1
            j = law.parent[j]
    return depth


def mujoco_vs_pinocchio() -> tuple[float, float]:
    """Largest |M| and |bias| gaps between MuJoCo's model of one arm and Pinocchio's (URDF) at a random state."""
    import mujoco
    import pinocchio as pin

    from formation.paper import PLANAR_2DOF_URDF

    model = mujoco.MjModel.from_xml_string(mujoco_xml(1))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    q, v = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
    data.qpos[:], data.qvel[:] = q, v
    mujoco.mj_forward(model, data)
    M = np.zeros((2, 2))
    try:  # MuJoCo >= 4: (m, d, dst); 3.x: (m, dst, d.qM)
        mujoco.mj_fullM(model, data, M)
    except TypeError:
        mujoco.mj_fullM(model, M, data.qM)
    pm = pin.buildModelFromUrdf(str(PLANAR_2DOF_URDF))
    pd = pm.createData()
    return float(np.abs(M - pin.crba(pm, pd, q)).max()), float(np.abs(data.qfrc_bias - pin.rnea(pm, pd, q, v, np.zeros(2))).max())


# -- the closed-form floor (numba) -------------------------------------------------------------


def make_floor():
    """The law with closed-form dynamics and semi-implicit Euler, compiled with numba; None without numba."""
    try:
        import numba
    except ImportError:
        return None
    a1 = I1 + M1 * R1**2 + I2 + M2 * (L1**2 + R2**2)
    a2 = I2 + M2 * R2**2
    a3 = M2 * L1 * R2
    g1, g2 = G0 * (M1 * R1 + M2 * L1), G0 * M2 * R2
    B, lam, beta, eps, K = (SECTION6_GAINS[k] for k in ("damping", "lam", "beta", "epsilon", "edge_gain"))
    e1, e2 = EFFORT

    @numba.njit(cache=False, fastmath=False)
    def floor(q, v, parent, order, edge_a, edge_b, ref_p, ref_v, ref_a, steps, dt):
        n = q.shape[0]
        vp = np.zeros((n, 2)); ap = np.zeros((n, 2)); pv = np.zeros((n, 2)); pa = np.zeros((n, 2))
        dq = np.zeros((n, 2)); dv = np.zeros((n, 2))
        for k in range(steps):
            dq[:] = 0.0; dv[:] = 0.0
            for e in range(edge_a.shape[0]):
                i, j = edge_a[e], edge_b[e]
                for c in range(2):
                    dq[i, c] += q[i, c] - q[j, c]; dq[j, c] -= q[i, c] - q[j, c]
                    dv[i, c] += v[i, c] - v[j, c]; dv[j, c] -= v[i, c] - v[j, c]
            for r in range(n):
                i = order[r]
                p = parent[i]
                if p < 0:
                    for c in range(2):
                        vp[i, c] = ref_v[k, c] - lam * (q[i, c] - ref_p[k, c])
                        ap[i, c] = ref_a[k, c] - lam * (v[i, c] - ref_v[k, c])
                else:
                    src_v = vp if k == 0 else pv
                    src_a = ap if k == 0 else pa
                    for c in range(2):
                        vp[i, c] = src_v[p, c] - eps * (q[i, c] - q[p, c])
                        ap[i, c] = src_a[p, c] - eps * (v[i, c] - v[p, c])
            for i in range(n):
                c2 = np.cos(q[i, 1]); s2 = np.sin(q[i, 1]); c1 = np.cos(q[i, 0]); c12 = np.cos(q[i, 0] + q[i, 1])
                m11 = a1 + 2 * a3 * c2; m12 = a2 + a3 * c2; m22 = a2
                h = a3 * s2
                vr1 = vp[i, 0] - beta * dq[i, 0]; vr2 = vp[i, 1] - beta * dq[i, 1]
                ar1 = ap[i, 0] - beta * dv[i, 0]; ar2 = ap[i, 1] - beta * dv[i, 1]
                v1 = v[i, 0]; v2 = v[i, 1]
                G1 = g1 * c1 + g2 * c12; G2 = g2 * c12
                u1 = G1 + m11 * ar1 + m12 * ar2 + h * (-v2 * vr1 - (v1 + v2) * vr2) - B * (v1 - vr1) - K * dq[i, 0]
                u2 = G2 + m12 * ar1 + m22 * ar2 + h * v1 * vr1 - B * (v2 - vr2) - K * dq[i, 1]
                u1 = min(e1, max(-e1, u1)); u2 = min(e2, max(-e2, u2))
                # forward dynamics: H a = u − C q̇ − G
                b1 = u1 - (h * (-v2 * v1 - (v1 + v2) * v2)) - G1
                b2 = u2 - (h * v1 * v1) - G2
                det = m11 * m22 - m12 * m12
                acc1 = (m22 * b1 - m12 * b2) / det; acc2 = (m11 * b2 - m12 * b1) / det
                v[i, 0] = v1 + dt * acc1; v[i, 1] = v2 + dt * acc2
                q[i, 0] += dt * v[i, 0]; q[i, 1] += dt * v[i, 1]
            pv[:] = vp; pa[:] = ap
        return q

    return floor


# -- formation ------------------------------------------------------------------------------


def run_formation(graph, settings: SimulationSettings, repeat: int, threads: int = 1):
    controller = DelayedFormationTracking(graph, SinusoidReference.paper(), **{
        k: SECTION6_GAINS[k] for k in ("damping", "lam", "beta", "epsilon")
    })
    best, result = np.inf, None
    for _ in range(repeat):
        compiled = CompiledFormation(controller, num_threads=threads)
        start = time.perf_counter()
        result = compiled.run(settings)
        best = min(best, time.perf_counter() - start)
    return best, result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 500, 5000])
    parser.add_argument("--repeat", type=int, default=3, help="best of this many runs per figure (default 3)")
    parser.add_argument("--threads", type=int, default=1,
                        help="threads of formation's compiled loop (default 1, as MuJoCo's single-threaded loop here)")
    args = parser.parse_args(argv)
    try:
        import mujoco
    except ImportError:
        print("MuJoCo is not installed: pip install -e '.[bench]'", file=sys.stderr)
        return 2
    print(f"formation vs MuJoCo {mujoco.__version__}: delayed tracking (eq. 46), 2-DOF arms, 1 kHz, torques saturated; "
          f"formation on {args.threads} thread(s), MuJoCo + NumPy on one")
    print(f"load average (1, 5, 15 min) at start: {loadavg()}")
    gap_m, gap_b = mujoco_vs_pinocchio()
    print(f"MuJoCo's model against Pinocchio's URDF at a random state: max |dM| = {gap_m:.1e}, max |d bias| = {gap_b:.1e}")
    floor = make_floor()
    if floor is None:
        print("closed-form floor: skipped (numba is not installed: pip install -e '.[bench]')")
    header = f"{'N':>5} {'steps':>6}  {'RK4 us':>8} {'Euler us':>8} {'MuJoCo us':>9} {'floor us':>8}  {'RK4/MJ':>6} {'Eul/MJ':>6} {'RK4/fl':>6} {'Eul/fl':>6}"
    print()
    print(header)
    print("-" * len(header))
    rows = []
    for count in args.sizes:
        duration = DURATIONS.get(count, 0.2)
        graph = tree_graph(count)
        law = Law.of(graph)
        rk4 = SimulationSettings(duration=duration, control_period=DT, saturate_torques=True)
        euler = dataclasses.replace(rk4, integrator="semi_implicit_euler")
        steps = rk4.samples
        wall_rk4, _ = run_formation(graph, rk4, args.repeat, args.threads)
        wall_euler, result = run_formation(graph, euler, args.repeat, args.threads)
        times = np.arange(steps + 1) * DT
        ref_p, ref_v, ref_a = (np.asarray(x, dtype=float) for x in SinusoidReference.paper().sample_many(times))
        q0 = np.zeros((count, 2))
        wall_mj = np.inf
        for _ in range(args.repeat):
            w, trajectory = run_mujoco(count, steps, law, ref_p, ref_v, ref_a, q0)
            wall_mj = min(wall_mj, w)
        gap = max(float(np.abs(result.q[str(k)][: steps + 1] - trajectory[:, k]).max()) for k in range(count))
        wall_floor = np.nan
        if floor is not None:
            order = np.argsort(_depth(law), kind="stable")
            floor(q0.copy(), np.zeros((count, 2)), law.parent, order, law.edge_a, law.edge_b, ref_p, ref_v, ref_a, 2, DT)  # compile
            wall_floor = np.inf
            for _ in range(args.repeat):
                q, v = q0.copy(), np.zeros((count, 2))
                start = time.perf_counter()
                floor(q, v, law.parent, order, law.edge_a, law.edge_b, ref_p, ref_v, ref_a, steps, DT)
                wall_floor = min(wall_floor, time.perf_counter() - start)
        per = lambda wall: 1e6 * wall / (count * steps)  # noqa: E731
        r = (per(wall_rk4), per(wall_euler), per(wall_mj), per(wall_floor))
        rows.append((count, *r, gap))
        print(
            f"{count:>5} {steps:>6}  {r[0]:>8.3f} {r[1]:>8.3f} {r[2]:>9.3f} {r[3]:>8.3f}  "
            f"{r[0] / r[2]:>6.2f} {r[1] / r[2]:>6.2f} {r[0] / r[3]:>6.1f} {r[1] / r[3]:>6.1f}"
            f"   max |q_MuJoCo - q_formation Euler| = {gap:.1e} rad"
        )
    print()
    print(f"load average (1, 5, 15 min) at end: {loadavg()}")
    print()
    for count, rk, eu, mj, fl, _ in rows:
        if count < 500:
            continue
        print(f"target N = {count}: formation RK4 <= 0.5x MuJoCo Euler: {rk / mj:.2f}x -> {'met' if rk / mj <= 0.5 else 'NOT met'}")
        print(f"target N = {count}: formation semi-implicit Euler <= 0.25x MuJoCo Euler: {eu / mj:.2f}x -> {'met' if eu / mj <= 0.25 else 'NOT met'}")
        if np.isfinite(fl):
            print(f"target N = {count}: formation within 10x of the closed-form floor: RK4 {rk / fl:.1f}x, Euler {eu / fl:.1f}x -> {'met' if eu / fl <= 10 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

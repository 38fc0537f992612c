"""The paper's Section VI in a few lines of library code.

Five 2-DOF planar arms (robots/planar_2dof.urdf) in the tree of Fig. 1
(1 -> {2, 3}, 2 -> {4, 5}), synchronisation constraints q_i - q_j = 0 (eq. 47),
the leader following eq. 48, all arms at rest at q = 0, delayed reference
propagation (eq. 46). Gains (formation.paper.SECTION6_GAINS): B = 4 N·m·s/rad,
λ = 20 1/s, β = 5, ε = 10, K = 20 N·m/rad; sampling period 1 ms, RK4 plant
integration with a 1 ms step, 10 s, torques saturated at the URDF's effort
limits (40 and 20 N·m).

Run:  python examples/paper_section6.py
"""

from formation import DelayedFormationTracking, SimulationSettings, SinusoidReference, simulate
from formation.paper import SECTION6_GAINS, section6_graph

graph = section6_graph(edge_gain=SECTION6_GAINS["edge_gain"])
controller = DelayedFormationTracking(
    graph,
    SinusoidReference.paper(),  # θ(t) = π/4 + (π/3) sin(π t) on both joints
    damping=SECTION6_GAINS["damping"],
    lam=SECTION6_GAINS["lam"],
    beta=SECTION6_GAINS["beta"],
    epsilon=SECTION6_GAINS["epsilon"],
)
settings = SimulationSettings(duration=10.0, control_period=1e-3, saturate_torques=True)
result = simulate(controller, settings)  # everyone starts at rest at q = 0

print(f"status: {result.status}, {len(result.time)} samples")
print(f"leader tracking error |q_L - q_Ld|: max {result.max_leader_error():.3e} rad, "
      f"last 5 s {result.max_leader_error(last_seconds=5.0):.3e} rad")
for edge in result.edge_names:
    print(f"formation error edge {edge}: max {result.max_formation_error(edge):.3e} rad, "
          f"last 5 s {result.max_formation_error(edge, last_seconds=5.0):.3e} rad")

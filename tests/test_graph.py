"""FormationGraph structure and the specific errors for input that makes no sense."""

from __future__ import annotations

import numpy as np
import pytest

from formation import (
    ConstantReference,
    Edge,
    FormationError,
    FormationGraph,
    FormationRegulation,
    FormationTracking,
    JointSynchronization,
    Robot,
    SimulationSettings,
    SinusoidReference,
)
from formation.errors import (
    ConstraintDimensionError,
    DisconnectedGraphError,
    DuplicateEdgeError,
    GainError,
    LeaderReferenceError,
    NotATreeError,
    RobotModelError,
    SimulationSettingsError,
    UnknownRobotError,
)
from formation.example_robots import example_robot_urdf
from formation.paper import SECTION6_TREE, planar_arms
from formation.shipped import ROBOTS_DIR

SYNC = JointSynchronization()


def test_tree_structure(paper_graph):
    assert paper_graph.is_tree
    assert paper_graph.order[0] == "1"
    assert paper_graph.parent("1") is None
    assert paper_graph.children("1") == ("2", "3")
    assert paper_graph.children("2") == ("4", "5")
    assert paper_graph.ancestors("5") == ("2", "1")
    assert set(paper_graph.neighbours("2")) == {"1", "4", "5"}
    # parents come before children in the top-down order
    position = {name: k for k, name in enumerate(paper_graph.order)}
    for parent, child in SECTION6_TREE:
        assert position[parent] < position[child]


def _check_depth_first(graph):
    order = graph.depth_first_order
    assert sorted(order) == sorted(graph.robot_names) and order[0] == graph.leader
    position = {name: k for k, name in enumerate(order)}
    parent = graph._tree.parent  # (the breadth-first spanning tree: the tree itself for a tree)
    for name in order[1:]:
        assert position[parent[name]] < position[name]
    # each subtree contiguous: a robot's descendants are the robots right after it
    size = {name: 1 for name in order}
    for name in reversed(order[1:]):
        size[parent[name]] += size[name]
    for name in order:
        inside = set(order[position[name]:position[name] + size[name]])
        assert all(other == name or parent[other] in inside for other in inside)


def test_depth_first_order_keeps_parents_first_and_subtrees_together(paper_graph):
    _check_depth_first(paper_graph)
    assert paper_graph.depth_first_order == ("1", "2", "4", "5", "3")  # (children in breadth-first order)
    # a random recursive tree, and a graph with cycles (over its breadth-first spanning tree)
    rng = np.random.default_rng(3)
    arms = planar_arms(30)  # ("1" .. "30")
    tree_edges = [Edge(str(int(rng.integers(1, k))), str(k), SYNC) for k in range(2, 31)]
    _check_depth_first(FormationGraph(arms, tree_edges, leader="1"))
    pairs = {frozenset((e.i, e.j)) for e in tree_edges}
    extra = [Edge(a, b, SYNC) for a, b in (("5", "9"), ("2", "27"), ("30", "3")) if frozenset((a, b)) not in pairs]
    assert extra
    _check_depth_first(FormationGraph(arms, tree_edges + extra, leader="1"))


def test_edge_gain_is_shared_by_both_ends(paper_graph):
    for index, edge in enumerate(paper_graph.edges):
        np.testing.assert_array_equal(paper_graph.edge_gain(index), 20.0 * np.eye(2))


@pytest.fixture
def arms():
    return planar_arms(4)


def _tracking(graph):
    return FormationTracking(graph, SinusoidReference.paper(), damping=4.0, lam=20.0, beta=5.0, epsilon=10.0)


@pytest.mark.parametrize(
    "build, error, words",
    [
        (lambda a: FormationGraph(a, [Edge("1", "9", SYNC)], "1"), UnknownRobotError, ["'9'", "'1', '2', '3', '4'"]),
        (lambda a: FormationGraph(a, [Edge("1", "2", SYNC)], "7"), UnknownRobotError, ["'7'"]),
        (
            lambda a: FormationGraph(a, [Edge("1", "2", SYNC), Edge("2", "1", SYNC), Edge("2", "3", SYNC), Edge("3", "4", SYNC)], "1"),
            DuplicateEdgeError,
            ["same robots", "('2', '1')"],
        ),
        (lambda a: FormationGraph(a, [Edge("1", "1", SYNC)], "1"), DuplicateEdgeError, ["itself"]),
        (lambda a: FormationGraph(a, [Edge("1", "2", SYNC), Edge("3", "4", SYNC)], "1"), DisconnectedGraphError, ["'3', '4'"]),
        (
            lambda a: FormationGraph(a, [Edge("1", "2", JointSynchronization([0.1, 0.2, 0.3]))], "1"),
            ConstraintDimensionError,
            ["offset has 3 entries", "2 joints"],
        ),
        (lambda a: FormationGraph(a, [Edge("1", "2", SYNC, -5.0)], "1"), GainError, ["positive definite", "('1', '2')"]),
        (lambda a: FormationGraph(a, [Edge("1", "2", SYNC, [[1.0, 0.5], [0.0, 1.0]])], "1"), GainError, ["symmetric"]),
        (lambda a: FormationGraph(a, [Edge("1", "2", SYNC, [1.0, 2.0, 3.0])], "1"), GainError, ["2 entries"]),
        (lambda a: FormationGraph(a + [a[0]], [], "1"), FormationError, ["'1'", "unique"]),
    ],
)
def test_bad_graph(arms, build, error, words):
    with pytest.raises(error) as caught:
        build(arms)
    for word in words:
        assert word in str(caught.value)


@pytest.mark.parametrize(
    "edges, index",
    [
        ([Edge("1", "2", SYNC), Edge("2", "1", SYNC)], 1),  # duplicate
        ([Edge("1", "2", SYNC), Edge("2", "3", SYNC), Edge("3", "3", SYNC)], 2),  # self-loop
        ([Edge("1", "9", SYNC)], 0),  # unknown robot
        ([Edge("1", "2", SYNC), Edge("2", "3", JointSynchronization([0.1, 0.2, 0.3]))], 1),  # constraint size
        ([Edge("1", "2", SYNC), Edge("2", "3", SYNC), Edge("3", "4", SYNC, -5.0)], 2),  # gain
    ],
)
def test_an_edge_error_carries_the_edge_index(arms, edges, index):
    with pytest.raises(FormationError) as caught:
        FormationGraph(arms, edges, "1")
    assert caught.value.edge_index == index


def test_errors_not_about_one_edge_have_no_edge_index(arms):
    with pytest.raises(DisconnectedGraphError) as caught:
        FormationGraph(arms, [Edge("1", "2", SYNC), Edge("3", "4", SYNC)], "1")
    assert caught.value.edge_index is None


def test_wrong_constraint_dimension_between_different_robots():
    ur5 = Robot.from_urdf("ur5", example_robot_urdf("ur_description/urdf/ur5_robot.urdf"))
    arm = planar_arms(1)[0]
    with pytest.raises(ConstraintDimensionError, match="equal joint counts"):
        FormationGraph([arm, ur5], [Edge("1", "ur5", SYNC)], "1")


def test_cycle_given_to_tracking(arms):
    cycle = [Edge("1", "2", SYNC), Edge("2", "3", SYNC), Edge("3", "4", SYNC), Edge("4", "1", SYNC)]
    graph = FormationGraph(arms, cycle, "1")
    assert not graph.is_tree
    with pytest.raises(NotATreeError, match="close a cycle"):
        _tracking(graph)
    # regulation accepts the same graph
    FormationRegulation(graph, [0.0, 0.0], damping=3.0, leader_stiffness=20.0)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"damping": -1.0}, ["damping B", "positive definite"]),
        ({"lam": 0.0}, ["lambda"]),
        ({"beta": -2.0}, ["beta", "positive"]),
        ({"epsilon": {"2": 1.0}}, ["missing", "'3'"]),
        ({"damping": {"1": 1.0, "2": 1.0, "3": 1.0, "4": 1.0, "5": 1.0, "6": 1.0}}, ["unknown", "'6'"]),
        ({"pinv_damping": -0.1}, ["pinv_damping"]),
    ],
)
def test_bad_tracking_gains(paper_graph, kwargs, words):
    gains = {"damping": 4.0, "lam": 20.0, "beta": 5.0, "epsilon": 10.0, **kwargs}
    with pytest.raises(GainError) as caught:
        FormationTracking(paper_graph, SinusoidReference.paper(), **gains)
    for word in words:
        assert word in str(caught.value)


def test_reference_of_wrong_size(paper_graph):
    with pytest.raises(LeaderReferenceError, match="2 joints"):
        FormationRegulation(paper_graph, ConstantReference([0.0, 0.0, 0.0]), damping=3.0, leader_stiffness=20.0)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"duration": 0.0, "control_period": 1e-3}, ["duration"]),
        ({"duration": 1.0, "control_period": -1e-3}, ["control_period"]),
        ({"duration": 1.0, "control_period": 1e-3, "integration_step": 2e-3}, ["integration_step"]),
        ({"duration": 1.0, "control_period": 1e-3, "integration_step": 0.3e-3}, ["whole multiple"]),
        ({"duration": 1.0, "control_period": 1e-3, "integrator": "rk45"}, ["'rk4'", "'semi_implicit_euler'"]),
    ],
)
def test_bad_settings(kwargs, words):
    with pytest.raises(SimulationSettingsError) as caught:
        SimulationSettings(**kwargs)
    for word in words:
        assert word in str(caught.value)


def test_bad_urdf(tmp_path):
    with pytest.raises(RobotModelError, match="not found"):
        Robot.from_urdf("x", tmp_path / "missing.urdf")
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'>")
    with pytest.raises(RobotModelError, match="cannot parse"):
        Robot.from_urdf("x", broken)
    assert (ROBOTS_DIR / "planar_2dof.urdf").is_file()

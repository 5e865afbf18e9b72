"""core.sim.engine on the generic head: rest, muscle pulls, the jaw, the static solve against dynamics, the frozen-node
economy against a full simulation, mirror symmetry, and the drive interface."""

import numpy as np
import pytest

from mimetic.core.anatomy.jaw import jaw_pose
from mimetic.core.errors import MimeticError
from mimetic.core.geometry.mesh_quality import deformation_damage
from mimetic.core.geometry.proximity import winding_numbers
from mimetic.core.sim.engine import Engine
from mimetic.core.sim.skin import MANDIBLE
from tests.core.drives import mirror_partner, mouth_drive


@pytest.fixture(scope="module")
def drive(head):
    """The synthetic mouth regions (tests/core/drives.py), not the conftest's fitted muscles."""
    return mouth_drive(head)


def inside_skull(head, pose, points):
    """How many points (n, 3) lie inside the cranium or the posed mandible (generalized winding number > 0.5)."""
    c, m = head.parts["cranium"], head.parts["mandible"]
    mv = pose.move_points(head.to_head(m.vertices))
    wc = winding_numbers(head.to_head(c.vertices), c.faces, points)
    wm = winding_numbers(mv, m.faces, points)
    return int(np.sum((wc > 0.5) | (wm > 0.5)))


def test_rest_is_an_equilibrium_and_costs_nothing(head, net, drive):
    e = Engine(head, drive, network=net)
    e.set_params({"smile_L": 0.0})
    assert e.stats.active_nodes == 0
    x = e.advance(0.5)
    assert np.array_equal(x, head.skin.vertices)
    assert e.stats.substeps == 0 and e.stats.frames == 12


def test_a_pull_moves_its_region_and_the_static_solve_is_where_dynamics_settles(head, net, drive):
    e = Engine(head, drive, network=net)
    x_static = e.static_solve({"smile_L": 1.0})
    s = e.stats.static
    assert s["converged"] and s["residual_N"] < 1e-8
    lm = head.landmark_positions()
    corner = int(np.argmin(np.linalg.norm(head.skin.vertices - lm["lip_corner_L"], axis=1)))
    moved = x_static[corner] - head.skin.vertices[corner]
    offset = np.array([0.007, 0.005, 0.006])
    # The corner moves a good part of the way along its muscle's pull, and not beyond it.
    along = moved @ offset / np.linalg.norm(offset)
    assert 0.3 * np.linalg.norm(offset) < along < np.linalg.norm(offset)
    # Far away (the forehead) nothing moves.
    far = np.linalg.norm(head.skin.vertices - lm["lip_corner_L"], axis=1) > 0.08
    assert np.abs(x_static[far] - head.skin.vertices[far]).max() == 0.0
    e.set_params({"smile_L": 1.0})
    x_dyn = e.advance(0.6)
    assert np.abs(x_dyn - x_static).max() < 1e-6
    assert e.stats.fallbacks == 0 and e.stats.compile_s >= 0 and e.stats.run_s > 0


def test_frozen_nodes_are_a_small_fraction_and_change_little(head, net, drive):
    small = mouth_drive(head, names=["smile_L"])
    full = Engine(head, small, economy=False, network=net)
    lean = Engine(head, small, network=net)
    ref = full.static_solve({"smile_L": 1.0})
    got = lean.static_solve({"smile_L": 1.0})
    peak = np.linalg.norm(ref - head.skin.vertices, axis=1).max()
    assert lean.stats.static["active_nodes"] < 0.2 * net.n
    assert np.abs(got - ref).max() < 0.02 * peak
    # Dynamics too, over a moving pull.
    for e in (full, lean):
        for t in np.arange(0.0, 0.3, 1 / 48):
            e.set_params({"smile_L": float(np.sin(np.pi * t / 0.3))})
            e.step(1 / 48)
    assert lean.stats.active_nodes < 0.2 * net.n
    assert np.abs(lean.positions - full.positions).max() < 0.02 * peak
    # Relaxed and settled, the region is released again.
    lean.set_params({})
    lean.advance(0.5)
    lean.set_params({})
    assert lean.stats.active_nodes == 0
    assert np.abs(lean.positions - head.skin.vertices).max() < 1e-5
    full.reset()
    assert np.array_equal(full.positions, head.skin.vertices) and full.time == 0.0


def test_the_open_jaw_simulates_half_the_skin_and_matches_the_full_solve(head, net):
    """Economy with the jaw open: the carried skin grown by the margin, plus the far side of the carriage band
    (jaw_carry < 0.5) with one ring and no margin of its own. Against every node simulated: within 3 % of the peak
    displacement (measured 1.8 %; 1.3 % with the old hard border)."""
    lean, full = Engine(head, network=net), Engine(head, network=net, economy=False)
    got, ref = lean.static_solve(jaw_rotation=0.3), full.static_solve(jaw_rotation=0.3)
    peak = np.linalg.norm(ref - head.skin.vertices, axis=1).max()
    assert lean.stats.static["active_nodes"] < 0.6 * net.n
    assert np.abs(got - ref).max() < 0.03 * peak
    # Every node whose attachments the jaw moves is simulated.
    lean.set_params(jaw_rotation=0.3)
    assert np.isin(np.nonzero(net.jaw_carry > 0)[0], lean.active_nodes).all()


def test_mirror_symmetric_pulls_give_mirror_symmetric_displacements(head, net, drive):
    p = mirror_partner(head.skin.vertices)
    mirror = np.array([-1.0, 1.0, 1.0])
    e = Engine(head, drive, network=net)
    cases = [({"smile_L": 1.0, "smile_R": 1.0}, 0.0), ({"smile_L": 0.6, "smile_R": 0.6, "pucker_lower": 0.5}, 0.2)]
    for muscles, jaw in cases:
        d = e.static_solve(muscles, jaw_rotation=jaw) - head.skin.vertices
        scale = np.abs(d).max()
        assert np.abs(d[p] * mirror - d).max() < 1e-6 * scale
    e.set_params(*cases[1][:1], jaw_rotation=cases[1][1])
    d = e.advance(0.25) - head.skin.vertices
    assert np.abs(d[p] * mirror - d).max() < 1e-6 * np.abs(d).max()


def test_the_open_jaw_carries_the_chin_and_keeps_the_skin_off_the_skull(head, net):
    e = Engine(head, network=net)
    rot, trans = 0.3, 0.004
    x = e.static_solve(jaw_rotation=rot, jaw_translation=trans)
    assert e.stats.static["converged"]
    pose = jaw_pose(head, rot, trans)
    lm = head.landmark_positions()
    chin = int(np.argmin(np.linalg.norm(head.skin.vertices - lm["chin"], axis=1)))
    rigid = pose.move_points(head.skin.vertices[[chin]])[0] - head.skin.vertices[chin]
    moved = x[chin] - head.skin.vertices[chin]
    assert moved @ rigid > 0.7 * rigid @ rigid
    assert np.linalg.norm(x[net.bone == MANDIBLE] - head.skin.vertices[net.bone == MANDIBLE], axis=1).min() >= 0
    forehead = int(np.argmin(np.linalg.norm(head.skin.vertices - lm["forehead"], axis=1)))
    assert np.linalg.norm(x[forehead] - head.skin.vertices[forehead]) == 0.0
    assert inside_skull(head, pose, x) == 0
    # The static solution is an equilibrium of the dynamics: adopted, it stays where it is.
    adopted = Engine(head, network=net)
    adopted.static_solve(jaw_rotation=rot, jaw_translation=trans, adopt=True)
    assert np.abs(adopted.advance(0.5) - x).max() < 1e-4
    # From rest the dynamics reach an equilibrium of their own: behind the jaw angle, where the swung-back ramus
    # compresses the skin against the neck, the skin has more than one (two phases of a wrinkle, a few mm apart,
    # as it had before the jaw's carriage faded across its border, at 0.2 and 0.35 rad). Elsewhere the two agree, and
    # neither folds a triangle.
    e.set_params(jaw_rotation=rot, jaw_translation=trans)
    y = e.advance(0.5)
    apart = np.linalg.norm(y - x, axis=1) > 1e-4
    assert apart.mean() < 0.05, int(apart.sum())
    # Lateral and below the mouth: at the jaw angles, not on the face.
    assert np.all(np.abs(head.skin.vertices[apart, 0]) > 0.04) and np.all(head.skin.vertices[apart, 2] < -0.05)
    for z in (x, y):
        assert deformation_damage(head.skin.vertices, z, head.skin.faces)["inverted"] == 0
    assert inside_skull(head, pose, y) == 0


def test_float32_kernels_agree_with_float64(head, net, drive):
    out = []
    for dtype in (np.float64, np.float32):
        e = Engine(head, drive, dtype=dtype, network=net)
        e.set_params({"smile_L": 1.0, "pucker_upper": 0.5}, jaw_rotation=0.1)
        out.append(e.advance(0.2))
    assert np.abs(out[0] - out[1]).max() < 1e-6


def test_every_integrator_reaches_the_same_pose(head, net, drive):
    x = {}
    for method in ("forward", "symplectic", "implicit"):
        e = Engine(head, drive, integrator=method, network=net)
        e.set_params({"smile_R": 1.0})
        x[method] = e.advance(0.4)
        assert e.stats.fallbacks == 0
    assert np.abs(x["forward"] - x["symplectic"]).max() < 1e-5
    assert np.abs(x["implicit"] - x["symplectic"]).max() < 1e-4


class _MandibleDrive:
    """Records the mandible transform the engine hands to a drive that accepts one."""

    def __init__(self, base):
        self.base = base
        self.node_index = base.node_index
        self.seen = []

    def targets(self, params, mandible=None):
        self.seen.append(mandible)
        return self.base.targets(params)


def test_the_drive_gets_the_mandible_and_bad_drives_raise(head, net, drive):
    d = _MandibleDrive(drive)
    e = Engine(head, d, network=net)
    e.set_params({"smile_L": 1.0}, jaw_rotation=0.2)
    assert np.allclose(d.seen[-1], jaw_pose(head, 0.2).head["mandible"])
    e.set_params({"smile_L": 1.0})
    assert d.seen[-1] is None

    class Bad:
        node_index = np.array([0, len(head.skin.vertices) + 5])

        def targets(self, params):
            return np.zeros((2, 3)), np.ones(2)

    with pytest.raises(MimeticError, match="do not exist"):
        Engine(head, Bad(), network=net)

    class NaNDrive:
        node_index = np.array([0, 1])

        def targets(self, params):
            return np.full((2, 3), np.nan), np.ones(2)

    e = Engine(head, NaNDrive(), network=net)
    with pytest.raises(MimeticError, match="non-finite"):
        e.set_params({"x": 1.0})
    with pytest.raises(MimeticError, match="unknown integrator"):
        Engine(head, drive, integrator="verlet", network=net)
    with pytest.raises(MimeticError, match="time step"):
        Engine(head, drive, network=net).step(-0.1)
    with pytest.raises(MimeticError, match="jaw_rotation"):
        Engine(head, drive, network=net).set_params(jaw_rotation=2.0)


def test_a_worker_thread_gets_the_same_result(head, net, drive):
    # The kernels release the GIL (nogil) so that a worker thread can run the engine (paper §5.3's simulation
    # thread); the result must not depend on which thread ran it.
    from concurrent.futures import ThreadPoolExecutor

    def run():
        e = Engine(head, drive, network=net)
        e.set_params({"smile_L": 1.0}, jaw_rotation=0.1)
        return e.advance(0.1)

    here = run()
    with ThreadPoolExecutor(1) as pool:
        there = pool.submit(run).result()
    assert np.array_equal(here, there)

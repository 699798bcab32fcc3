import math

import numpy as np
import pytest

from fleet_core.grid import ExplorationGrid, cells_per_side, f_expl, footprint_reach

pytestmark = pytest.mark.unit


def test_geometry_of_the_paper_field():
    g = ExplorationGrid(78.0, 2.5, 5.0)
    assert g.n == 32 == cells_per_side(78.0, 2.5)       # ceil(31.2)
    assert cells_per_side(75.0, 2.5) == 30
    assert g.centres[0] == 1.25 and g.centres[-1] == 78.75
    assert footprint_reach(5.0, 2.5) == 2


def test_f_expl_values():
    np.testing.assert_allclose(f_expl(np.array([0.0, 2.5, 5.0, 7.0]), 5.0), [1.0, 0.5, 0.0, 0.0], atol=1e-15)
    assert f_expl(1.0, 5.0) == pytest.approx(0.5 * (1 + math.cos(math.pi / 5)))


def test_observe_at_a_cell_centre():
    g = ExplorationGrid(10.0, 2.5, 5.0)          # 4 x 4 cells, centres 1.25 .. 8.75
    idx, vals = g.observe(np.array([[3.75, 3.75]]))   # centre of cell (row 1, col 1)
    assert g.G[1, 1] == 1.0
    assert g.G[1, 2] == pytest.approx(0.5)            # 2.5 m away
    assert g.G[2, 2] == pytest.approx(0.5 * (1 + math.cos(math.pi * 2.5 * math.sqrt(2) / 5)))
    assert g.G[1, 3] == 0.0                           # exactly r_max away
    assert g.G[3, 3] == 0.0
    assert len(idx) == np.count_nonzero(g.G) and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(g.G.reshape(-1)[idx], vals)


def test_update_is_a_max_and_reports_only_rises():
    g = ExplorationGrid(10.0, 2.5, 5.0)
    g.observe(np.array([[3.75, 3.75]]))
    before = g.G.copy()
    idx, _ = g.observe(np.array([[6.25, 3.75]]))      # one cell to the right
    assert np.all(g.G >= before)
    assert 1 * 4 + 1 not in idx.tolist()              # (1, 1) already at 1
    assert g.G[1, 2] == 1.0


def test_copies_agree_whatever_the_order_of_deltas():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 78, size=(40, 2))
    truth = ExplorationGrid(78, 2.5, 5)
    truth.observe(pts)
    deltas = []
    for q in pts:
        g = ExplorationGrid(78, 2.5, 5)
        deltas.append(g.observe(q[None]))
    copy = ExplorationGrid(78, 2.5, 5)
    for k in rng.permutation(len(deltas)):
        copy.apply_delta(*deltas[k])
    np.testing.assert_array_equal(copy.G, truth.G)


def test_coverage_percent():
    g = ExplorationGrid(10.0, 2.5, 5.0)
    g.G[:] = 0.5
    g.G[0, 0] = 1.0
    assert g.coverage_pct() == pytest.approx(100 * (15 * 0.5 + 1) / 16)


def test_vehicle_outside_the_field_sees_only_cells_in_reach():
    g = ExplorationGrid(10.0, 2.5, 5.0)
    idx, _ = g.observe(np.array([[-20.0, -20.0]]))
    assert idx.size == 0 and g.G.sum() == 0


def test_several_positions_report_each_risen_cell_once_with_its_final_value():
    g = ExplorationGrid(10.0, 2.5, 5.0)
    # two vehicles one cell apart: their footprints overlap, and cell (1, 2) rises for both
    idx, vals = g.observe(np.array([[3.75, 3.75], [6.25, 3.75]]))
    assert np.all(np.diff(idx) > 0)                   # ascending, each cell once
    np.testing.assert_array_equal(g.G.reshape(-1)[idx], vals)
    assert idx.tolist() == np.flatnonzero(g.G).tolist()
    assert g.G[1, 2] == 1.0 and vals[idx.tolist().index(1 * 4 + 2)] == 1.0   # 0.5, then 1.0
    # the same positions one at a time end in the same map
    h = ExplorationGrid(10.0, 2.5, 5.0)
    h.observe(np.array([[3.75, 3.75]]))
    h.observe(np.array([[6.25, 3.75]]))
    np.testing.assert_array_equal(g.G, h.G)

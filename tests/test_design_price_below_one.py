"""``riccati.budget_price`` where the design price lies below 1 per W with a floor of 0: the bracket is found by
shrinking towards 0 (found by the mutation pass of issue 17: no test reached that branch).

Oracle: the bracket itself, recomputed with ``solve_channel_averaged_riccati`` and ``stationary_power``.
"""
from __future__ import annotations

import numpy as np

from groundstation.policies.riccati import (affine_term, budget_price, solve_channel_averaged_riccati,
                                            stationary_power)
from test_riccati_policy import small_plant


def power(plant, price):
    sol = solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, plant.err_var, price, plant.p_d)
    return sum(stationary_power(sol, affine_term(sol, plant.a, plant.target_gain), plant))


def test_a_design_price_below_one_is_bracketed_to_two_percent():
    plant = small_plant()
    budget = 0.9 * power(plant, 0.0) + 0.1 * power(plant, 1.0)  # between the free power and the power at price 1
    sol, s_mat = budget_price(plant, budget, 0.0)
    assert 0.0 < sol.price < 1.0
    assert sum(stationary_power(sol, s_mat, plant)) <= budget < power(plant, sol.price / 1.03)
    np.testing.assert_allclose(s_mat, affine_term(sol, plant.a, plant.target_gain), rtol=1e-12)


def test_the_riccati_solver_names_what_is_wrong_with_its_input():
    import pytest

    plant = small_plant()
    with pytest.raises(ValueError, match=r"^delivery probability 0.0 not in \(0, 1\]$"):
        solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, 0.0, 1.0, 0.0)
    with pytest.raises(ValueError, match=r"^delivery probability 1.5 not in \(0, 1\]$"):
        solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, 0.0, 1.0, 1.5)
    with pytest.raises(ValueError, match=r"expected \(9M, 9M\), \(M, 9, 9\), \(M, 9, 9\)$"):
        solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b[:1], 0.0, 1.0)

"""The planner benchmark's lock-step accounting: the share of evaluated tree iterations
that belong to a member still planning, against a hand count."""

import numpy as np
import pytest

from eval.bench.planner import useful_iteration_fraction


@pytest.mark.parametrize("group, expected", [(1, 1.0), (2, 8 / (2 * 3 + 2 * 2)), (4, 8 / (4 * 3))])
def test_a_lock_step_group_runs_as_long_as_its_longest_member(group, expected):
    iterations = np.array([3, 1, 2, 2])  # groups of 2: (3, 1) runs 3 + 3, (2, 2) runs 2 + 2
    assert useful_iteration_fraction(iterations, group) == pytest.approx(expected)

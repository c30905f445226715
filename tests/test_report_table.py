"""The evaluation table shows a 95% CI only where the seeds gave different values."""

from agents import policy_factories
from clarity_gym.evaluation import evaluate, format_table, paired_differences, summary_rows


def test_identical_runs_show_no_spread():
    # the default coverage config draws nothing from the seed: every seed gives the same episode
    res = evaluate("ClarityCoverage-v0", policy_factories(["greedy", "ergodic-uniform"]), [0, 1, 2], {"grid_shape": (16, 16)},
                   max_steps=5, progress=False)
    table = format_table(summary_rows(res))
    assert "±" not in table
    assert table.count("3 identical runs") == 2
    paired = format_table(paired_differences(res, "greedy"))
    assert "±" not in paired and "1 identical runs" not in paired and "3 identical runs" in paired


def test_differing_runs_keep_their_ci():
    res = evaluate("ClarityCoverage-v0", policy_factories(["greedy"]), [0, 1], {"grid_shape": (16, 16), "start": "random"},
                   max_steps=5, progress=False)
    table = format_table(summary_rows(res))
    assert "±" in table and "identical" not in table


def test_a_value_all_seeds_share_reads_all_equal():
    rows = [{"policy": "p", "seeds": 4, "a": (0.5, 0.1), "b": (1.0, 0.0), "steps": 10.0},
            {"policy": "q", "seeds": 1, "a": (0.5, 0.0), "b": (1.0, 0.0), "steps": 10.0}]
    lines = format_table(rows).splitlines()
    assert "+0.5000 ± 0.1000" in lines[2] and "+1.0000 (all equal)" in lines[2]
    # a single seed: its half-width 0 is printed as it is, nothing claims the seeds agree
    assert "identical" not in lines[3] and "+1.0000 ± 0.0000" in lines[3]

"""scenarios.targets: each target's verdict from synthetic suite rows with known answers."""

from __future__ import annotations

import pytest

from scenarios.targets import fair_fight_rows, hybrid_rows, summary_table, targets_table


def _rows(test, variant, controller, values, metric="pos_rmse"):
    return [
        {"test": test, "variant": variant, "controller": controller, "seed": s, metric: v,
         "pos_iae": 10 * v}
        for s, v in enumerate(values)
    ]  # fmt: skip


def _suite(**lines) -> dict:
    """nmpc and nmpc_adaptive on the memory and nominal conditions, and ``lines``: name ->
    {(test, variant): [values of one run each]}."""
    rows: dict[str, list] = {}
    base = {
        "nmpc": {("memory", "lemniscate"): 0.08, ("memory", "square"): 0.12,
                 ("lemniscate", "nominal"): 0.02, ("square", "nominal"): 0.03,
                 ("mine", "nominal"): 0.02, ("unseen", "nominal"): 0.02},
        "nmpc_adaptive": {("memory", "lemniscate"): 0.03, ("memory", "square"): 0.04,
                          ("lemniscate", "nominal"): 0.02, ("square", "nominal"): 0.02},
    }  # fmt: skip
    for name, cells in base.items():
        for (test, variant), value in cells.items():
            rows.setdefault(test, []).extend(_rows(test, variant, name, [value, value]))
    for name, cells in lines.items():
        for (test, variant), values in cells.items():
            rows.setdefault(test, []).extend(_rows(test, variant, name, values))
    return rows


def _verdicts(rows: list[str]) -> dict[str, str]:
    return {r.split("|")[1].strip(): r.split("|")[-2].strip() for r in rows}


def test_a_line_s_value_is_the_mean_over_its_training_seeds():
    memory = {("memory", "lemniscate"): [0.04, 0.06], ("memory", "square"): [0.06, 0.06]}
    seed1 = {("memory", "lemniscate"): [0.10, 0.10], ("memory", "square"): [0.06, 0.06]}
    rows = fair_fight_rows(_suite(ppo_paths=memory, ppo_paths_seed1=seed1))
    row = next(r for r in rows if r.startswith("| memory <= nmpc |"))
    # seed 0 mean 0.05, seed 1 0.10: the line's 0.075 <= nmpc's 0.08; square 0.06 <= 0.12
    assert "ppo_paths (2 training seeds) | 0.0750 / 0.0600 | met |" in row
    row = next(r for r in rows if r.startswith("| memory <= 1.5 nmpc_adaptive |"))
    # 1.5 x (0.03, 0.04) = (0.045, 0.06): 0.075 misses, 0.06 meets; one miss is a miss
    assert "0.0450 / 0.0600 m" in row and row.endswith("| missed |")


def test_the_closest_line_is_the_one_with_the_smallest_worst_ratio():
    a = {("lemniscate", "nominal"): [0.020], ("square", "nominal"): [0.040]}  # 1.14 worst
    b = {("lemniscate", "nominal"): [0.024], ("square", "nominal"): [0.034]}  # 0.97 worst
    verdicts = _verdicts(fair_fight_rows(_suite(td3_paths=a, sac_paths=b)))
    assert verdicts["nominal"] == "met"
    row = next(r for r in fair_fight_rows(_suite(td3_paths=a, sac_paths=b)) if "| nominal |" in r)
    assert "sac_paths (1 training seed) | 0.0240 / 0.0340 |" in row


def test_every_fair_fight_agent_s_worst_seed_is_checked():
    good = {("lemniscate", "nominal"): [0.03], ("square", "nominal"): [0.05]}
    bad = {("lemniscate", "nominal"): [0.12], ("square", "nominal"): [0.05]}
    rows = fair_fight_rows(_suite(td3_paths=good, td3_paths_seed1=bad, ppo_paths=good))
    row = next(r for r in rows if r.startswith("| worst training seed"))
    assert "(2 fair-fight agents, 3 seeds in all)" in row
    assert "td3_paths (the worst) | 0.1200 / 0.0500 | missed |" in row


def test_lstm_pairs_count_on_each_memory_reference():
    def memory(lemniscate, square):
        return {("memory", "lemniscate"): [lemniscate], ("memory", "square"): [square]}

    lines = {
        "ppo_paths": memory(0.05, 0.05), "ppo_lstm_paths": memory(0.04, 0.06),
        "td3_paths": memory(0.05, 0.05), "td3_lstm_paths": memory(0.05, 0.06),
        "sac_paths": memory(0.05, 0.05), "sac_lstm_paths": memory(0.04, 0.04),
    }  # fmt: skip
    rows = [r for r in fair_fight_rows(_suite(**lines)) if r.startswith("| LSTM <= MLP")]
    lemniscate, square = rows
    assert "| ppo_lstm, td3_lstm, sac_lstm | 3 of 3 pairs run | met |" in lemniscate  # = is at
    assert "| sac_lstm | 1 of 3 pairs run | missed |" in square


def test_the_routes_compare_seed_0_of_each_learned_agent_with_the_nmpc():
    lines = {
        "ppo_paths": {("mine", "nominal"): [0.024], ("unseen", "nominal"): [0.026]},
        "ppo_paths_seed1": {("mine", "nominal"): [0.001]},  # a seed, not a line's head
    }
    rows = {r.split("|")[1].strip(): r for r in fair_fight_rows(_suite(**lines))}
    assert "ppo_paths (seed 0) | 0.0240 (1.20 x nmpc) | met |" in rows["mine within 1.25 nmpc"]
    assert rows["unseen within 1.25 nmpc"].endswith("| 0.0260 (1.30 x nmpc) | missed |")


def test_hybrids_against_nmpc_and_their_teacher():
    residual = {
        ("memory", "lemniscate"): [0.07], ("memory", "square"): [0.13],
        ("lemniscate", "nominal"): [0.02], ("square", "nominal"): [0.03],
    }  # fmt: skip
    distilled = {
        ("memory", "lemniscate"): [0.036], ("memory", "square"): [0.05],
        ("lemniscate", "nominal"): [0.026], ("square", "nominal"): [0.026],
    }  # fmt: skip
    rows = hybrid_rows(_suite(td3_residual=residual, nmpc_distilled=distilled))
    verdicts = _verdicts(rows)
    assert verdicts["td3_residual <= nmpc, every test"] == "missed"  # 0.13 > 0.12 on memory square
    assert "worse on memory square" in rows[0]
    assert verdicts["td3_residual <= nmpc_adaptive, memory, one reference"] == "missed"
    # 1.3, 1.3, 1.2, 1.25 x the teacher: within 1.3 everywhere
    assert verdicts["nmpc_distilled within 1.3 nmpc_adaptive"] == "met"


def test_a_distilled_policy_s_training_seeds_pool_and_stay_out_of_the_fair_fight():
    def cells(lemniscate, square):
        return {("lemniscate", "nominal"): [lemniscate], ("square", "nominal"): [square],
                ("memory", "lemniscate"): [0.039], ("memory", "square"): [0.052]}  # fmt: skip

    lines = {
        "nmpc_distilled": cells(0.026, 0.026),  # 1.3 x the teacher's 0.02
        "nmpc_distilled_seed1": cells(0.030, 0.026),  # 1.5 x: the line's mean is 1.4 x
        "ppo_paths": cells(0.05, 0.05),
    }
    suite = _suite(**lines)
    rows = hybrid_rows(suite)
    assert len(rows) == 1 and "nmpc_distilled (2 training seeds)" in rows[0]
    assert "lemniscate nominal 1.40x" in rows[0] and rows[0].endswith("| missed |")
    # the students are better than ppo_paths on nominal ground but compete in no fair-fight row
    fair = fair_fight_rows(suite)
    assert fair and not any("distilled" in r for r in fair)


def test_the_summary_table_shows_each_line_over_the_training_seeds_that_ran():
    lines = {
        "ppo_paths": {("lemniscate", "nominal"): [0.02, 0.04], ("mine", "nominal"): [0.03]},
        "ppo_paths_seed1": {("lemniscate", "nominal"): [0.06], ("mine", "nominal"): [0.5]},
        "ppo": {("lemniscate", "nominal"): [0.09]},  # the study's line: not in the summary
    }
    table = summary_table(_suite(**lines)).splitlines()
    assert table[0] == (
        "| controller | lemniscate | square | lemniscate, hidden slip | square, hidden slip "
        "| mine | unseen zigzag |"
    )
    rows = {line.split("|")[1].strip(): line for line in table[2:]}
    assert list(rows) == ["`nmpc`", "`nmpc_adaptive`", "`ppo_paths` (2 seeds)"]
    # seed 0 0.03, seed 1 0.06: 0.045; on the mine 0.03 and 0.5 (the suite runs seed 0 there)
    want = "| `ppo_paths` (2 seeds) | 0.0450 | - | - | - | 0.2650 | - |"
    assert rows["`ppo_paths` (2 seeds)"] == want
    assert "| 0.0200 | 0.0300 | 0.0800 | 0.1200 | 0.0200 | 0.0200 |" in rows["`nmpc`"]


def test_no_summary_without_a_fair_fight_agent_or_a_hybrid():
    assert summary_table(_suite(ppo={("lemniscate", "nominal"): [0.09]})) == ""


@pytest.mark.parametrize("rows", [{}, {"lemniscate": _rows("lemniscate", "nominal", "pi", [0.1])}])
def test_no_target_without_the_runs_it_needs(rows):
    assert targets_table(rows) == ""

"""The report's hybrid and paths tables: the hybrids beside the classical controllers and
the paper's best agent (chosen by its nominal pos_rmse); each agent beside its paths
version."""

from scenarios.suite_report import best_paper_agent, hybrid_table, paths_table


def _row(test, controller, pos_rmse, variant="nominal"):
    return {
        "test": test,
        "variant": variant,
        "controller": controller,
        "seed": 0,
        "pos_rmse": pos_rmse,
        "pos_iae": 10 * pos_rmse,
        "tvu": 5.0,
        "step_ms_median": 0.1,
    }


def _rows_by_test(hybrid=True):
    out = {}
    for test in ("lemniscate", "square"):
        out[test] = [
            _row(test, "nmpc", 0.02),
            _row(test, "pi", 0.03),
            _row(test, "td3", 0.05 if test == "lemniscate" else 0.09),  # mean 0.07
            _row(test, "sac", 0.08 if test == "lemniscate" else 0.04),  # mean 0.06: best
        ]
        if hybrid:
            out[test].append(_row(test, "td3_residual", 0.015))
    return out


def test_the_best_paper_agent_has_the_lowest_mean_over_both_references():
    assert best_paper_agent(_rows_by_test()) == "sac"  # not td3, best on the lemniscate
    assert best_paper_agent({"lemniscate": [_row("lemniscate", "nmpc", 0.02)]}) is None


def test_the_table_shows_classical_best_agent_and_hybrids_only():
    table = hybrid_table(_rows_by_test())
    names = [line.split("|")[3].strip() for line in table.splitlines()[2:]]
    assert names == ["pi", "nmpc", "sac", "td3_residual"] * 2  # registry order, per test
    residual = [line for line in table.splitlines() if "| td3_residual |" in line]
    assert [line.split("|")[5].strip() for line in residual] == ["0.0150", "0.0150"]


def test_no_table_without_a_hybrid():
    assert hybrid_table(_rows_by_test(hybrid=False)) == ""


def test_the_paths_table_pairs_each_agent_with_its_paths_version():
    rows = {
        "lemniscate": [
            _row("lemniscate", "td3", 0.05),
            _row("lemniscate", "td3_paths", 0.02),
            _row("lemniscate", "sac", 0.04),  # no paths version: left out
            _row("lemniscate", "nmpc", 0.02),
        ]
    }
    lines = paths_table(rows).splitlines()
    assert len(lines) == 3 and lines[2] == "| lemniscate | nominal | td3 | 0.0500 | 0.0200 | 0.40 |"
    assert paths_table({"lemniscate": rows["lemniscate"][2:]}) == ""

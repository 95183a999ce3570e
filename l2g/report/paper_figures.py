"""The paper's own figures (../paper, Tables I and II and the time-complexity table), printed in
reports/tables.md beside ours for reference. They were measured by the authors on their data
(ShapeNetSem-8 with the GPNet simulator's annotations, YCB), not on this suite's sets: a
reference for the shape of the results, not a target for the numbers.

Keys: the paper's method name -> our model name (None: not reproduced here); values in
percent at k = 10, 30, 50, 100.
"""

from __future__ import annotations

KS = (10, 30, 50, 100)

# Table I, "Extended Test Set" of ShapeNetSem-8 (the paper calls it the more reliable testbed).
TABLE_I = {
    "source": "paper Table I, ShapeNetSem-8 extended test set (authors' data and simulator)",
    "rows": {
        "GPNet*": (
            "gpnet",
            [87.0, 85.4, 79.2, 59.5],
            [89.6, 87.9, 83.7, 68.1],
            [7.6, 15.5, 24.5, 34.4],
        ),
        "L2G": (
            "l2g",
            [91.0, 89.0, 87.2, 81.4],
            [94.9, 96.0, 96.2, 95.8],
            [19.1, 29.1, 34.0, 39.8],
        ),
        "GPNet*+DeCo": (
            "gpnet_deco",
            [91.2, 89.5, 83.1, 68.5],
            [89.2, 86.3, 82.9, 72.3],
            [7.5, 15.9, 25.0, 34.7],
        ),
        "L2G+DeCo": (
            "l2g_deco",
            [93.0, 92.1, 90.7, 83.2],
            [96.4, 96.5, 96.4, 95.4],
            [20.3, 31.0, 36.5, 41.5],
        ),
    },
}

# Table II (left), YCB-8: unseen objects from another shape distribution, the analogue of
# our external set.
TABLE_II = {
    "source": "paper Table II (left), YCB-8 (authors' data and simulator)",
    "rows": {
        "GPNet*": (
            "gpnet",
            [27.9, 28.9, 30.1, 21.9],
            [54.0, 53.7, 52.2, 37.7],
            [3.0, 8.0, 14.3, 18.6],
        ),
        "L2G": (
            "l2g",
            [44.6, 42.8, 42.1, 39.0],
            [75.8, 76.6, 76.3, 73.0],
            [16.5, 23.6, 27.2, 33.3],
        ),
        "GPNet*+DeCo": (
            "gpnet_deco",
            [54.9, 48.7, 42.6, 32.7],
            [80.0, 72.7, 63.5, 51.0],
            [7.5, 15.8, 20.5, 26.2],
        ),
        "L2G+DeCo": (
            "l2g_deco",
            [52.5, 53.4, 51.6, 46.3],
            [77.7, 78.7, 78.4, 76.5],
            [17.3, 23.6, 27.5, 33.8],
        ),
    },
}

# The time-complexity table of Fig. 4: inference time per shape in seconds (min, max).
TIMING = {
    "source": "paper Fig. 4 table, seconds per shape on the authors' GPU machine",
    "rows": {
        "GPNet*": ("gpnet", 0.909, 50.861),
        "L2G": ("l2g", 0.001, 0.339),
        "GPNet*+DeCo": ("gpnet_deco", 0.935, 46.897),
        "L2G+DeCo": ("l2g_deco", 0.016, 0.365),
    },
}

# Table II (right), YCB-76: simulation success only (76 objects, 259 poses, 10 views each).
TABLE_II_YCB76 = {
    "source": "paper Table II (right), YCB-76 (authors' data and simulator)",
    "rows": {
        "GPNet*": ("gpnet", [28.9, 29.2, 27.2, 20.8]),
        "L2G": ("l2g", [45.0, 44.6, 43.8, 41.2]),
        "GPNet*+DeCo": ("gpnet_deco", [40.3, 39.2, 38.0, 34.1]),
        "L2G+DeCo": ("l2g_deco", [43.6, 44.0, 43.9, 42.2]),
    },
}

# The sample-complexity figures the text gives (Fig. 4, fourth plot; simulation success
# @10 on the extended test set, as its "GPNet at 1 (87.0)" is Table I's): "L2G at 0.25
# (89.7)", "L2G+DeCo at 0.5 (91.7)".
FRACTIONS = {("l2g", 0.25): 89.7, ("l2g_deco", 0.5): 91.7}

BLOCK = {"sim_success": 0, "rule_success": 1, "coverage": 2}  # a row's figures, in order
SETS = {"extended": TABLE_I, "YCB-8": TABLE_II, "YCB-76": TABLE_II_YCB76}


def paper_value(runs, metric: str, k: int | None, paper_set: str) -> float | None:
    """The paper's figure (percent) for what a claim's term reads: `runs` (model, study,
    variant, fraction: l2g.report.claims.Runs) at `metric` and top-k% `k` on the paper's
    test set `paper_set` (a key of SETS); None where the paper gives none (Fig. 4's studies
    are plots, but for the sample-complexity figures of its text)."""
    if k not in KS or metric not in BLOCK or runs.variant != "full":
        return None
    if runs.study == "fractions":
        at = FRACTIONS.get((runs.model, runs.fraction))
        return at if at is not None and paper_set == "extended" and k == 10 else None
    if runs.study != "main" or runs.fraction != 1.0:
        return None
    for model, *blocks in SETS[paper_set]["rows"].values():
        if model == runs.model and BLOCK[metric] < len(blocks):
            return blocks[BLOCK[metric]][KS.index(k)]
    return None

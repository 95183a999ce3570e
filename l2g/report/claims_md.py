"""reports/claims.md: a summary (what holds here, what does not, what no test of this size
can decide, what the paper's own test sets could not decide either), the commits of the
rules and of the metrics (the rules must come first), the rules, and every claim's rows
beside the paper's sentence."""

from __future__ import annotations

import math
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from l2g.report.claims import (
    ALPHA,
    FAILS,
    HOLDS,
    INCONCLUSIVE,
    MARGIN,
    NOT_MEASURED,
    paper_scale_margin,
)
from l2g.report.evidence import PAPER_TESTS, POWER
from l2g.report.paper_claims import NOT_REPRODUCED, TIMED_SHAPES, plain
from l2g.report.resampling import N_BOOT

# The modules whose text is the rules: their last commit is the rules' commit.
RULE_FILES = ("l2g/report/claims.py", "l2g/report/paper_claims.py",
              "l2g/report/resampling.py", "l2g/report/evidence.py")  # fmt: skip


def _git(root: Path, *args: str) -> subprocess.CompletedProcess | None:
    try:
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True)
    except OSError:
        return None


def rules_commit(root: Path) -> str:
    """The last commit that changed a file of RULE_FILES ("+changes" where one differs from
    it in the work tree; "unknown" outside git)."""
    done = _git(root, "log", "-1", "--format=%h", "--", *RULE_FILES)
    if done is None or done.returncode != 0 or not done.stdout.strip():
        return "unknown"
    dirty = _git(root, "status", "--porcelain", "--", *RULE_FILES)
    return done.stdout.strip() + ("+changes" if dirty and dirty.stdout.strip() else "")


def order_line(root: Path, rules: str, metrics: Iterable[str]) -> str:
    """Whether the rules' commit came before (is an ancestor of, or is) every metrics
    commit, in words."""
    made = sorted({m for m in metrics if m})
    if not made:
        return f"Rules at commit `{rules}`; the metrics name no commit: the order is unknown."
    names = ", ".join(f"`{m}`" for m in made)
    files = ", ".join(RULE_FILES)
    head = f"Rules at commit `{rules}` (the last commit of {files}); metrics made at {names}."
    if "unknown" in (rules, *made) or "+changes" in rules:
        return head + " The order cannot be checked (a commit unknown, or rules changed since)."
    later = []
    for m in made:
        base = m.removesuffix("+changes")
        check = _git(root, "merge-base", "--is-ancestor", rules, base)
        if check is None or check.returncode not in (0, 1):
            return head + f" The order cannot be checked (`{base}` is not in this history)."
        if check.returncode == 1:
            later.append(m)
    if later:
        return head + (" **The rules are not an ancestor of " + ", ".join(f"`{m}`" for m in later)
                       + ": they were changed after those metrics were made.**")  # fmt: skip
    return head + " The rules' commit comes first: they were fixed before these metrics."


def rules_text() -> str:
    minimal, clear, _ = paper_scale_margin()
    return (
        "**The statistic.** Success (or coverage) @k of a model on a test object: the mean over "
        "the object's views of the share of its top-k% grasps that succeed, **a view without a "
        "grasp counting as 0**; a row of a claim compares runs by the mean over the test objects "
        "of the paired difference, every object kept (the same definition as the first block of "
        "Tables I and II in reports/tables.md). The authors' variant, views without a grasp left "
        "out (so that an object left without a grasp drops out of both sides), is shown beside "
        "each row ('left out') and decides nothing. **Uncertainty**: a bootstrap by the design's "
        f"units ({N_BOOT} replicates, fixed seed): on the procedural set the objects within their "
        "category, on the external set the source meshes with all their poses, and whole seeds "
        "of a run where it has several, each drawing n - 1 of its n units (Rao and Wu's "
        "rescaling: the unbiased variance of a mean); the interval is the estimate +- t(0.975, df) "
        "x its standard error, df the units less the strata. **A row** holds when its one-sided "
        f"t tests at {100 * ALPHA:.1f}% put the true value inside the claim's bounds: above 0 "
        f"('greater'), within +-{100 * MARGIN:.1f} points ('same'), above -{100 * MARGIN:.1f} "
        f"('equal or better'), below +{100 * MARGIN:.1f} ('minimal'). The margin is the paper's "
        f"own scale: the largest difference it calls minimal ({100 * minimal:.1f} points, DeCo "
        f"on L2G on YCB-76) and the smallest it calls clear ({100 * clear:.1f}, DeCo on L2G on "
        "the extended test set) bracket it. **A claim over several rows** (k, swept values, "
        "metrics) holds when every row holds and does not hold when a row lies beyond its "
        f"bounds after a Holm correction over the claim's rows (family-wise {100 * ALPHA:.1f}%); "
        f"else it is inconclusive. So a false 'holds' and a false 'does not hold' each happen at "
        f"most {100 * ALPHA:.1f}% of the time, whatever the number of rows (README: the rates "
        "simulated for every claim shape). **Detectable**: the smallest true distance from the "
        f"bound the row's test finds with {100 * POWER:.0f}% power, (t + 0.84) x se. **To "
        "decide** is a projection, not a promise: the test objects at which an effect of the "
        "estimated size would be decided with that power (the standard error shrinking as "
        "1 / sqrt(objects)), with its range over the row's 95% interval (to infinity where the "
        "interval reaches the bound: the true effect may sit on it). **The paper's test**: the "
        "standard error the paper's own test set would have, from this row's variance components "
        "(between meshes, objects and views), and the power with which it decides the effect the "
        "paper reports (' >= ' where the metrics hold no per-view values: the views' share then "
        "counts as the objects', an upper bound on the error). Test sizes: "
        + "; ".join(t.describe() for t in PAPER_TESTS.values())
        + f"; timing: {TIMED_SHAPES} shapes assumed (the paper does not say). Nothing is tuned on "
        "the test sets."
    )


def _pct(x: float | None, scale: float, unit: str, sign: bool = True) -> str:
    if x is None:
        return ""
    return f"{scale * x:+.2f}{unit}" if sign else f"{scale * x:.2f}{unit}"


def _count(n: float) -> str:
    return "∞" if not math.isfinite(n) else f"{math.ceil(n)}"


def _to_decide(r: Mapping[str, Any]) -> str:
    if r["verdict"] != INCONCLUSIVE:
        return "-"
    t = r.get("to_decide")
    if not t:
        return ""
    return f"{_count(t['point'])} ({_count(t['least'])} to {_count(t['most'])})"


def _paper_cell(r: Mapping[str, Any], scale: float, unit: str) -> str:
    p = r.get("paper")
    if not p:
        return "-"
    chance = f"{'>=' if p['lower_bound'] else ''}{100 * p['power']:.0f}%"
    against = "" if p["inside"] else ", its own figure against it"
    return f"{_pct(p['effect'], scale, unit)}: {chance}{against}"


def paper_decides(row: Mapping[str, Any]) -> str:
    """Whether the paper's own test set decides the paper's own effect at every row with a
    figure, with POWER: "yes", "no", "partly (n of m rows)", or "no figure in the paper"."""
    papers = [r.get("paper") for r in row["per_k"]]
    known = [p for p in papers if p]
    if not known:
        return "no figure in the paper"
    decided = sum(p["power"] >= POWER for p in known)
    against = sum(not p["inside"] for p in known)
    text = "yes" if decided == len(known) else "no" if decided == 0 else "partly"
    text += f" ({decided} of {len(known)} rows"
    text += f"; its own figure against it in {against}" if against else ""
    if any(p["lower_bound"] for p in known):
        text += "; powers are lower bounds"
    test = known[0]["test"]
    name = PAPER_TESTS[test].name if test in PAPER_TESTS else f"{TIMED_SHAPES} timed shapes"
    return text + f"; {name})"


def undecidable(row: Mapping[str, Any]) -> bool:
    """An inconclusive claim that no test of this size could decide: at some row the
    paper's effect (or, without one, for a 'same' row a true difference of 0) lies closer to
    the bound than this test's detectable difference."""
    for r in row["per_k"]:
        if r.get("estimate") is None:
            return True
        lo, hi = r["lo"], r["hi"]
        p = r.get("paper")
        effect = p["effect"] if p else (0.0 if math.isfinite(lo) and math.isfinite(hi) else None)
        if effect is None:
            continue
        distance = min(abs(effect - e) for e in (lo, hi) if math.isfinite(e))
        if distance < r["detectable"]:
            return True
    return False


def summary(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The summary at the top of claims.md."""

    def names(sel: Iterable[Mapping[str, Any]]) -> str:
        listed = [f"`{r['id']}`" for r in sel]
        return ", ".join(listed) if listed else "none"

    by = {v: [r for r in rows if r["verdict"] == v] for v in (HOLDS, FAILS, INCONCLUSIVE)}
    stuck = [r for r in by[INCONCLUSIVE] if undecidable(r)]
    paper = [r for r in rows if r["verdict"] != NOT_MEASURED
             and paper_decides(r).split(" ")[0] in ("no", "partly")
             and not paper_decides(r).startswith("no figure")]  # fmt: skip
    measured = [r for r in rows if r["verdict"] != NOT_MEASURED]
    lower = any((r.get("paper") or {}).get("lower_bound") for row in rows for r in row["per_k"])
    bound = "; lower bounds on the power, the metrics holding no per-view values" if lower else ""
    return [
        "## Summary",
        "",
        f"- Hold here ({len(by[HOLDS])} of {len(measured)} measured): {names(by[HOLDS])}.",
        f"- Do not hold here ({len(by[FAILS])}): {names(by[FAILS])}.",
        f"- Inconclusive ({len(by[INCONCLUSIVE])}), of which no test of this size could decide "
        f"{len(stuck)} (the paper's effect, or no difference for a 'same' claim, within the "
        f"detectable difference at some row): {names(stuck)}; the others: "
        f"{names(r for r in by[INCONCLUSIVE] if r not in stuck)}.",
        f"- Not measured ({len(rows) - len(measured)}): "
        f"{names(r for r in rows if r['verdict'] == NOT_MEASURED)}.",
        f"- The paper's own test set could not decide either ({len(paper)}: at some row the "
        f"paper's own effect is decided with less than {100 * POWER:.0f}% power, at the "
        f"variance measured here{bound}): {names(paper)}.",
        "",
    ]


def claims_markdown(
    rows: Sequence[Mapping[str, Any]],
    profile: str,
    commit: str,
    imported: bool = False,
    order: str = "",
) -> str:
    """reports/claims.md (imported: the unseen set is the released YCB-76, which then is not
    among the results not reproduced; order: `order_line`)."""
    lines = [
        "# The paper's claims, checked",
        "",
        f"Profile `{profile}`, commit `{commit}`. Written by the `report` stage from "
        "reports/metrics/*.json and reports/timing.json.",
        "",
        order or "Rules' commit: not given.",
        "",
        *summary(rows),
        "## Rules",
        "",
        rules_text(),
        "",
        "## Claims",
        "",
        "| claim (the paper's words) | section | setting, k | ours | 95% interval | left out "
        "(objects) | detectable | units | to decide (objects, projection) | the paper's effect: "
        "its test's power | p holds / fails (Holm) | verdict there | verdict | the paper's test "
        "decides it |",
        "|---" * 14 + "|",
    ]
    for row in rows:
        head = f"{row['claim']} (`{row['id']}`). Paper: “{plain(row.get('quote', ''))}”"
        if not row["per_k"]:
            lines.append(f"| {head} | {row['section']} | | | | | | | | | | | {row['verdict']} "
                         f"({row.get('reason', '')}) | |")  # fmt: skip
            continue
        scale, unit = (1.0, "") if row.get("kind") == "ratio" else (100.0, " pts")
        for i, r in enumerate(row["per_k"]):
            first = i == 0
            at = ", ".join(([r["at"]] if r.get("at") else [])
                           + ([f"{r['k']}%"] if r["k"] is not None else []))  # fmt: skip
            if r["estimate"] is None:
                ours, interval, power, p = "no object scored in every run", "", "", ""
            else:
                ours = _pct(r["estimate"], scale, unit)
                interval = f"[{_pct(r['low'], scale, '')}, {_pct(r['high'], scale, '')}]"
                power = _pct(r["detectable"], scale, unit, sign=False)
                p = f"{r['p_hold']:.3f} / {r['p_fail_holm']:.3f}"
            left = "" if r.get("left_out") is None else (
                f"{_pct(r['left_out'], scale, unit)} ({r['left_out_objects']})")  # fmt: skip
            cells = [head if first else "", row["section"] if first else "", at, ours, interval,
                     left, power, r.get("units", ""), _to_decide(r), _paper_cell(r, scale, unit),
                     p, r["verdict"], row["verdict"] if first else "",
                     paper_decides(row) if first else ""]  # fmt: skip
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Not reproduced", ""]
    lines += [
        f"- {what}: {why}." for what, why in NOT_REPRODUCED if not (imported and "YCB" in what)
    ]
    return "\n".join(lines) + "\n"

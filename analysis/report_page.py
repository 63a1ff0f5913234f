"""The Markdown of a results page (analysis/report.py): what was run, a table of cells per task with its reading,
the figures with theirs, the per-actor scores, every cell's rerun command, and every run left out and why.

Every sentence is made from the records, so regenerating the page from the same records gives it byte for byte.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.cells import label_value
from analysis.grids import algo_label, env_label
from analysis.paper import published_frame
from analysis.provenance import PAPER_STEPS, PAPER_WINDOW, budget_line, final_windows, paper_share
from analysis.report import Report, skipped_path
from analysis.report_cells import MIN_SEEDS, ROMAN, ReportCell, significant
from analysis.rescoring import POLICIES, UNSCORED
from analysis.stats import summarize
from analysis.tables import ALPHA
from rdr.messages.wording import number_ranges, plural
from rdr.storage.run_record import Status

REMEDIES = {  # what to do about a run of each status but completed
    Status.RUNNING: "still running, or stopped less than --stale-minutes ago: wait, then rerun its command (it "
                    "resumes)",
    Status.INTERRUPTED: "rerun its command: it resumes from its last verified checkpoint",
    Status.FAILED: "read the error in its result.json; rerun its command to resume from its checkpoint, or add "
                   "retry=restart to start again",
    Status.DIVERGED: "rerun its command with retry=diverged (resumes from the last good checkpoint) or retry=restart",
    Status.PRUNED: "stopped by the tuner (python -m rdr.tune): not a result",
    UNSCORED: "lacks the per-actor evaluations a re-scoring needs",
}
DAMAGED_REMEDY = ("restore the files from where they were copied; or move the directory away and rerun the cell's "
                  "command, which trains it again")


def render(report: Report) -> str:
    sections = [_header(report), _summary(report), _what_was_run(report), *_task_sections(report), _figures(report),
                _per_actor(report), _commands(report), _left_out(report)]
    return "\n\n".join(s.rstrip("\n") for s in sections if s) + "\n"


def _header(report: Report) -> str:
    sweeps = sorted({str(r.identity.get("sweep", "?")) for r in report.runset.runs})
    roots = " ".join(report.roots)
    return (f"# Results: {', '.join(f'`{s}`' for s in sweeps)}\n\n"
            f"Made by `python -m analysis report {roots} --out {report.out.as_posix()}` from the run records under "
            f"{', '.join(f'`{r}`' for r in report.roots)}. Every number is recomputed from those records "
            "(result.json, eval.csv), and the same records give this page byte for byte.")


def _summary(report: Report) -> str:
    """The page in a few lines: per task, how many RDR cells differ from their base beyond the CI and which way,
    what the paper's tables hold for the task, and the budget against the paper's."""
    lines = ["## Summary", ""]
    frame = published_frame()
    for env in dict.fromkeys(c.env for c in report.cells):
        compared = [c for c in report.cells if c.env == env and c.comparison is not None]
        beyond = [c for c in compared if c.comparison.beyond_ci]
        if compared:
            verb = "differs" if len(compared) == 1 else "differ"
            text = (f"- {env_label(env)}: {len(beyond)} of {plural(len(compared), 'RDR cell')} with a base {verb} "
                    f"from it beyond the 95% CI{_ways(beyond)}; by the means alone, "
                    f"{_ways(compared, bare=True)}")
        else:
            text = f"- {env_label(env)}: no RDR cell and its base have {MIN_SEEDS} completed seeds each yet"
        tables = sorted(set(frame[frame.env == env].table))
        text += (f"; the paper reports this task in Table {', '.join(ROMAN[t] for t in tables)}" if tables else
                 "; the paper's tables do not report this task")
        lines.append(text + ".")
        lines += _best_betas([c for c in report.cells if c.env == env], frame)
    steps = sorted({r.total_steps for r in report.runset.runs})
    if steps and steps != [PAPER_STEPS]:
        lines.append(f"- Budget: {', '.join(f'{s:,}' for s in steps)} environment steps per run, "
                     f"{paper_share(max(steps))} of the paper's {PAPER_STEPS:,}: compare directions, not levels.")
    return "\n".join(lines)


def _ways(cells: list[ReportCell], bare: bool = False) -> str:
    """How many of the compared cells lie above and below their base: "1 higher, 2 lower", in parentheses after
    a space unless `bare` ("" for no cell)."""
    text = ", ".join(f"{n} {w}" for w, n in sorted(Counter(c.comparison.direction for c in cells).items()))
    if bare or not cells:
        return text
    return f" ({text})"


def _best_betas(cells: list[ReportCell], frame: pd.DataFrame) -> list[str]:
    """Per algorithm run at more than one RDR beta, the beta with the highest mean, beside the beta the paper
    chose from its Table III (and the tasks that table covers)."""
    lines = []
    for algo in dict.fromkeys(c.algo for c in cells):
        rdr = [c for c in cells if c.algo == algo and c.beta > 0 and c.ci is not None]
        if len(rdr) < 2:
            continue
        best = max(rdr, key=lambda c: summarize(c.finals).mean)
        published = frame[(frame.algo == algo) & (frame.table == 3) & (frame.beta > 0)]
        line = (f"  - {algo_label(algo)}: of beta {', '.join(label_value(c.beta) for c in rdr)}, beta = "
                f"{label_value(best.beta)} has the highest mean")
        if not published.empty:
            envs = " and ".join(env_label(e) for e in dict.fromkeys(published.env))
            chosen = published.loc[published.groupby("env")["mean"].idxmax(), "beta"]
            line += (f"; the paper's Table III ({envs}) has beta = "
                     f"{' and '.join(label_value(b) for b in dict.fromkeys(chosen))} highest")
        lines.append(line + ".")
    return lines


def _what_was_run(report: Report) -> str:
    runs, prov = report.runset.runs, report.provenance
    lines = ["## What was run", ""]
    for plan in report.plans:
        lines.append(f"- **Sweep** `{report.relative(plan.root)}`: `{plan.launch_line}`, "
                     f"{plural(len(plan.jobs), 'job')} planned")
    statuses = Counter(r.status for r in runs)
    found = ", ".join(f"{n} {s}" for s, n in sorted(statuses.items(), key=lambda item: item[0] != Status.COMPLETED))
    missing = sum(len(seeds) for _, _, seeds in report.not_started)
    again = ([f"{plural(prov.resumed, 'run')} resumed from a checkpoint"] if prov.resumed else []) + \
        ([f"{plural(prov.restarted, 'run')} started again from step 0"] if prov.restarted else [])
    attempts = ", ".join(again) or "each in one attempt"
    lines.append(f"- **Runs**: {plural(len(runs), 'run directory', 'run directories')} read ({found}), {attempts}"
                 + (f"; {plural(missing, 'planned job')} not started" if missing else "")
                 + (f"; {len(report.runset.skipped)} unreadable or damaged" if report.runset.skipped else ""))
    budgets = {tuple(sorted(r.budget.items())): r.budget for r in runs if r.budget}
    for budget in budgets.values():
        lines.append(f"- **Budget** {budget_line(budget)}")
    lines.append(f"- **Seeds**: {number_ranges(r.seed for r in runs) or 'none'}")
    for (commit, dirty), n in sorted(prov.commits.items(), key=lambda item: str(item[0])):
        tree = "with uncommitted changes" if dirty else "clean working tree"
        lines.append(f"- **Code**: commit `{commit or 'unknown'}` ({tree}): {plural(n, 'run')}")
    for versions, n in sorted(prov.versions.items()):
        lines.append(f"- **Packages**: {versions or 'not recorded'}: {plural(n, 'run')}")
    for machine, n in sorted(prov.machines.items()):
        lines.append(f"- **Machine**: {machine}: {plural(n, 'attempt')}")
    if prov.slurm_attempts:
        lines.append(f"- **SLURM**: {plural(prov.slurm_attempts, 'attempt')} ran as SLURM jobs")
    cost = (f"- **Cost**: {prov.cpu_hours:.2f} CPU-hours spent in {plural(prov.attempts, 'attempt')} (each attempt's "
            "training wall time x its torch threads)")
    if prov.estimated_cpu_hours is not None:
        cost += (f"; the dry run prices the steps they trained at {prov.estimated_cpu_hours:.2f} CPU-hours (the "
                 "reference machine's rates, rdr/config/rates.py)")
    lines.append(cost)
    return "\n".join(lines)


def _num(value: float) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.3f}"


def _seeds(cell: ReportCell) -> str:
    done = cell.completed_seeds
    planned = f"{len(cell.planned)}" if cell.planned is not None else f"{len(cell.runs)} found"
    return f"{len(done)}/{planned}" + (f" ({number_ranges(done)})" if done else "")


def _versus(cell: ReportCell, bases: set[tuple]) -> str:
    if cell.beta == 0:
        return "base" if cell.key in bases else "-"
    if cell.base is None:
        return "no base"
    if cell.comparison is None:
        return f"fewer than {MIN_SEEDS} seeds a side"
    diff, mark = cell.comparison.difference, ""
    if significant(cell.comparison):
        mark = " ↑" if diff.value > 0 else " ↓"
    return f"{diff.value:+.3f} [{diff.low:+.3f}, {diff.high:+.3f}]{mark} (p = {cell.comparison.p_value:.2g})"


def _paper(cell: ReportCell) -> str:
    if cell.paper is None:
        return "-"
    return f"{_num(cell.paper.mean)} ± {_num(cell.paper.std)} (Table {cell.paper.table})"


def _budget_note(cells: list[ReportCell]) -> str:
    steps = sorted({r.total_steps for c in cells for r in c.runs})
    if steps == [PAPER_STEPS] or not any(c.paper for c in cells):
        return "the published mean ± std"
    ours = ", ".join(f"{s:,}" for s in steps)
    windows = final_windows([r for c in cells for r in c.runs])
    window = (f"; our final return averages the evaluations of the last {windows} steps, the paper's those of the "
              f"last {PAPER_WINDOW:,}" if windows else "")
    return (f"the published mean ± std after {PAPER_STEPS:,} steps, {PAPER_STEPS / max(steps):g}x this budget "
            f"({ours}){window}")


def _task_sections(report: Report) -> list[str]:
    """Per task, its table of cells with what the columns are, and the reading of each RDR cell against its base."""
    sections = []
    for env in dict.fromkeys(c.env for c in report.cells):
        cells = [c for c in report.cells if c.env == env]
        bases = {c.base.key for c in cells if c.base is not None}
        lines = [f"## {env_label(env)}", "", "| cell | final return | 95% CI | seeds | vs beta = 0 | paper |",
                 "|---|---|---|---|---|---|"]
        for cell in cells:
            s = summarize(cell.finals)
            ci = f"[{_num(cell.ci.low)}, {_num(cell.ci.high)}]" if cell.ci else "-"
            value = f"{_num(s.mean)} ± {_num(s.std)}" if s.n > 1 else _num(s.mean)
            lines.append(f"| {cell.name} | {value} | {ci} | {_seeds(cell)} | {_versus(cell, bases)} | "
                         f"{_paper(cell)} |")
        lines += ["", "Final return: mean ± std (ddof 1) over the completed seeds. 95% CI (given "
                  f"{MIN_SEEDS} or more seeds): percentile bootstrap of "
                  f"the mean ({report.reps} resamples of the seeds, random state {report.seed}). Vs beta = 0: the "
                  "difference of means from the same algorithm's beta = 0 cell with its bootstrap interval, ↑ or ↓ "
                  f"where Welch's t-test gives p < {ALPHA:g} (a test the paper does not make: its tables mark in "
                  f"bold the higher mean). Paper: {_budget_note(cells)}.", "",
                  "**Reading.**", "", *_readings(cells)]
        sections.append("\n".join(lines))
    return sections


def _readings(cells: list[ReportCell]) -> list[str]:
    lines, frame = [], published_frame()
    for cell in cells:
        if cell.comparison is None or cell.base is None:
            continue
        diff, ours = cell.comparison.difference, cell.comparison.direction
        verdict = f"{ours} than its base" + (" beyond the CI" if cell.comparison.beyond_ci else ", within the CI")
        line = (f"- {cell.name}: {verdict} ({_num(summarize(cell.finals).mean)} against "
                f"{_num(summarize(cell.base.finals).mean)}, difference {diff.value:+.3f} [{diff.low:+.3f}, "
                f"{diff.high:+.3f}]).")
        paper, base_paper = cell.paper, cell.base.paper
        if paper and base_paper:
            theirs = "higher" if paper.mean > base_paper.mean else "lower"
            agree = "the same direction as ours" if theirs == ours else "the opposite direction to ours"
            line += (f" The paper (Table {paper.table}): {_num(paper.mean)} against {_num(base_paper.mean)}, "
                     f"{theirs}: {agree}.")
        else:
            line += f" {_not_published(cell, frame)}"
        lines.append(line)
    return lines or [f"- No RDR cell and its base have {MIN_SEEDS} or more completed seeds each."]


def _not_published(cell: ReportCell, frame: pd.DataFrame) -> str:
    """Where the paper has the cell's method at its beta, when it has not the pair on this task."""
    rows = frame[(frame.algo == cell.algo) & np.isclose(frame.beta, cell.beta) & (frame.env != cell.env)]
    if rows.empty:
        return "The paper does not report this beta for this method."
    tables = sorted(set(rows.table))
    envs = " and ".join(env_label(e) for e in dict.fromkeys(rows.env))
    return (f"The paper reports it on {envs} only (Table {', '.join(ROMAN[t] for t in tables)}), not on "
            f"{env_label(cell.env)}.")


def _figures(report: Report) -> str:
    lines = ["## Figures"]
    for shown in report.shown:
        lines += ["", f"### {shown.title}", "", f"![{shown.title}]({shown.stem}.png)", "",
                  f"{shown.reading} Numbers: [{shown.stem}.csv]({shown.stem}.csv)."]
    lines += [f"\n{note}" for note in report.notes]
    return "\n".join(lines)


def _per_actor(report: Report) -> str:
    multi = [c for c in report.cells if c.n_actors > 1 and c.ci is not None]
    if not multi:
        return ""
    lines = ["## Per-actor scores", "", "Each actor of a multi-actor run is also evaluated alone (eval.csv). Shown "
             "here where a re-scoring's mean final return lies outside the 95% CI of the method's own rule; they "
             "are never used to pick the reported number (docs/analysis.md)."]
    shown = [(c, policy, mean) for c in multi for policy, mean in c.rescored.items()]
    if not shown:
        return "\n".join([*lines, "", f"None of the {plural(len(multi), 'multi-actor cell')} differs so."])
    lines += ["", "| cell | rule (95% CI) | re-scoring | its mean |", "|---|---|---|---|"]
    for cell, policy, mean in shown:
        rule = f"{_num(summarize(cell.finals).mean)} [{_num(cell.ci.low)}, {_num(cell.ci.high)}]"
        lines.append(f"| {env_label(cell.env)}: {cell.name} | {rule} | `{policy}`: {POLICIES[policy]} | {_num(mean)} |")
    return "\n".join(lines)


def _commands(report: Report) -> str:
    lines = ["## Rerun commands", "", "From the repository root. A command trains its cell's seeds in the run "
             "directories it names (under `runs/`, or `run_root=DIR`), skipping those already completed there: in "
             "a fresh clone it trains them all again, to compare with the records read here; `seed=N` runs one "
             "seed.", "",
             "| cell | command |", "|---|---|"]
    lines += [f"| {env_label(c.env)}: {c.name} | `{report.commands[c.key]}` |" for c in report.cells]
    return "\n".join(lines)


def _left_out(report: Report) -> str:
    lines = ["## Not in the tables", ""]
    unfinished = [r for r in report.runset.runs if r.status != Status.COMPLETED]
    for run in unfinished:
        error = (run.error or "").strip().splitlines()
        lines.append(f"- `{report.relative(run.path)}`: {run.status}" + (f" ({error[0]})" if error else "")
                     + f" at step {run.steps:,}: {REMEDIES.get(run.status, 'see its result.json')}")
    for plan, key, seeds in report.not_started:
        cell = " ".join(f"{k}={v}" for k, v in key)
        lines.append(f"- not started: {cell} seed {number_ranges(int(s) for s in seeds)}: `{plan.rerun_command(key)}` "
                     "runs it")
    for line in report.runset.skipped:
        path, _, why = line.partition(": ")
        lines.append(f"- `{report.relative(skipped_path(line))}`: unreadable or damaged ("
                     f"{why.splitlines()[0]}): {DAMAGED_REMEDY}")
    for line in report.plan_problems:
        path, _, why = line.partition(": ")
        lines.append(f"- `{report.relative(Path(path))}`: the sweep's plan is unreadable ({why}), so its planned jobs "
                     "are unknown: its runs count the seeds found")
    for line in report.runset.warnings:
        lines.append(f"- warning: {line}")
    if len(lines) == 2:
        lines.append("Nothing: every planned run completed and every record passed its checks.")
    return "\n".join(lines)


def cells_frame(report: Report) -> pd.DataFrame:
    """The numbers of the cell tables, one row per cell."""
    rows = []
    for cell in report.cells:
        s, diff = summarize(cell.finals), cell.comparison.difference if cell.comparison else None
        rows.append({"env": cell.env, "algo": cell.algo, "beta": cell.beta, "n_actors": cell.n_actors,
                     "other_keys": cell.extra, "mean": s.mean, "std": s.std, "ci_low": cell.ci.low if cell.ci else None,
                     "ci_high": cell.ci.high if cell.ci else None, "completed": s.n,
                     "planned": len(cell.planned) if cell.planned is not None else None,
                     "seeds": number_ranges(cell.completed_seeds) or "none",
                     "diff_vs_base": diff.value if diff else None, "diff_low": diff.low if diff else None,
                     "diff_high": diff.high if diff else None,
                     "welch_p": cell.comparison.p_value if cell.comparison else None,
                     "paper_table": cell.paper.table if cell.paper else None,
                     "paper_mean": cell.paper.mean if cell.paper else None,
                     "paper_std": cell.paper.std if cell.paper else None,
                     "command": report.commands[cell.key]})
    return pd.DataFrame(rows)

"""The paper's Tables I-III from run directories: cells, marks, caption, and markdown/LaTeX/CSV output."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace

import pandas as pd

from analysis.grids import N_SEEDS, CellKey, Row, TableSpec, check_overlap, describe_cells, env_label
from analysis.paper import published
from analysis.rescoring import policy_sentence
from analysis.runs import Run, RunSet, check_paper_cells, runs_by_key
from analysis.stats import Summary, summarize, welch_pvalue
from rdr.messages.wording import plural
from rdr.storage.run_record import Status

ALPHA = 0.05
FORMATS = ("markdown", "latex", "csv")
_PM, _PM_LATEX = " ± ", r" \pm "


@dataclass(frozen=True)
class Cell:
    row: Row
    env: str
    values: tuple[float, ...]
    """Final returns of the cell's completed runs, one per seed."""
    expected: int = N_SEEDS
    bold: bool = False
    dagger: bool = False
    p_value: float = math.nan
    """Welch's p-value of the comparison that decides the dagger (NaN where there is none)."""
    paper: tuple[float, float] | None = None

    @property
    def summary(self) -> Summary:
        return summarize(self.values)

    @property
    def paper_delta(self) -> float:
        """(our mean - published mean) / published std."""
        if self.paper is None:
            return math.nan
        return (self.summary.mean - self.paper[0]) / self.paper[1]


@dataclass(frozen=True)
class Table:
    spec: TableSpec
    cells: dict[tuple[str, str], Cell]
    """Keyed by (row label, env)."""
    caption: str
    notes: tuple[str, ...]
    compare_paper: bool

    def cell(self, row: Row, env: str) -> Cell:
        return self.cells[(row.label, env)]


def build_table(spec: TableSpec, runset: RunSet, compare_paper: bool = False, policy: str = "rule") -> Table:
    """Aggregate the completed runs of each cell; raise GridMismatchError if none is in the grid. ``policy``
    names the policy the runs' returns are (analysis/rescoring.py: the caller re-scores the runs)."""
    by_key = runs_by_key(runset.runs)
    expected = spec.cells()
    check_overlap(f"table {spec.number}", expected, set(by_key))
    check_paper_cells(f"table {spec.number}", runset.runs, expected)
    reference = published(spec.number) if compare_paper else {}
    cells = {}
    for row in spec.rows:
        for env in spec.envs:
            runs = by_key.get((row.algo, env, row.beta, row.n_actors), [])
            values = tuple(r.final_return for r in runs if r.status == Status.COMPLETED)
            cells[(row.label, env)] = Cell(row, env, values, paper=reference.get((row.algo, row.beta, env)))
    cells = _mark(spec, cells)
    in_grid = [r for key in expected for r in by_key.get(key, [])]
    outside = {key for key in by_key if key not in expected}
    return Table(
        spec,
        cells,
        f"{_caption(spec, in_grid, compare_paper)} {policy_sentence(policy)}",
        _notes(cells, in_grid, outside, runset),
        compare_paper,
    )


def _mark(spec: TableSpec, cells: dict[tuple[str, str], Cell]) -> dict[tuple[str, str], Cell]:
    """Bold and dagger: against the baseline row ("baseline" tables) or among an algorithm's rows ("best")."""
    marked = dict(cells)
    for env in spec.envs:
        if spec.marking == "baseline":
            for row in spec.rows:
                base = spec.baseline_of(row)
                if base is None:
                    continue
                ours, theirs = cells[(row.label, env)], cells[(base.label, env)]
                if not (ours.values and theirs.values):
                    continue
                p = welch_pvalue(ours.values, theirs.values)
                marked[(row.label, env)] = replace(
                    ours, bold=ours.summary.mean > theirs.summary.mean, dagger=p < ALPHA, p_value=p
                )
        else:
            for algo in dict.fromkeys(r.algo for r in spec.rows):
                group = [cells[(r.label, env)] for r in spec.rows if r.algo == algo]
                ranked = sorted((c for c in group if c.values), key=lambda c: c.summary.mean, reverse=True)
                if not ranked:
                    continue
                p = welch_pvalue(ranked[0].values, ranked[1].values) if len(ranked) > 1 else math.nan
                marked[(ranked[0].row.label, env)] = replace(ranked[0], bold=True, dagger=p < ALPHA, p_value=p)
    return marked


def _protocol(runs: list[Run]) -> str:
    budgets = sorted(
        {
            (
                r.budget.get("total_steps"),
                r.budget.get("final_window"),
                r.budget.get("eval_episodes"),
                r.budget.get("eval_every"),
                r.budget.get("name", "?"),
            )
            for r in runs
            if r.status == Status.COMPLETED
        },
        key=str,
    )
    texts = [
        f"the last {fw} of {total} environment steps ({plural(episodes, 'deterministic episode')} every {every} steps; "
        f"budget {name})"
        for total, fw, episodes, every, name in budgets
    ]
    if not texts:
        return "the last final_window steps of the budget"
    return texts[0] if len(texts) == 1 else "MIXED budgets: " + "; ".join(texts)


def _caption(spec: TableSpec, runs: list[Run], compare_paper: bool) -> str:
    text = (
        f"Table {spec.paper_id} (reproduction): {spec.title}. Each cell is the mean ± sample standard "
        f"deviation (ddof = 1) over seeds of each run's final return: its mean evaluation return over "
        f"{_protocol(runs)}. n/N marks a cell with n < N = {N_SEEDS} completed seeds. "
    )
    if spec.marking == "baseline":
        text += (
            "Bold: Ours+X has a higher mean than X (the paper's rule). "
            f"†: Welch's t-test of Ours+X against X gives two-sided p < {ALPHA}."
        )
    else:
        text += (
            "Bold: the beta with the highest mean for that algorithm and task. "
            f"†: Welch's t-test of the bold cell against the runner-up gives two-sided p < {ALPHA}."
        )
    if compare_paper:
        text += " Paper: the published mean ± std, and Δ = (reproduced mean − published mean) / published std."
    return text


def _notes(
    cells: dict[tuple[str, str], Cell], in_grid: list[Run], outside: set[CellKey], runset: RunSet
) -> tuple[str, ...]:
    notes = []
    empty = [f"{label} on {env_label(env)}" for (label, env), c in cells.items() if not c.values]
    if empty:
        verb = "has" if len(empty) == 1 else "have"
        notes.append(f"{len(empty)} of {plural(len(cells), 'cell')} {verb} no completed run: {', '.join(empty)}.")
    short = sum(1 for c in cells.values() if 0 < len(c.values) < c.expected)
    if short:
        notes.append(f"{plural(short, 'cell')} {'has' if short == 1 else 'have'} fewer than {N_SEEDS} completed seeds.")
    excluded = Counter(r.status for r in in_grid if r.status != Status.COMPLETED)
    if excluded:
        counts = ", ".join(f"{n} {status}" for status, n in sorted(excluded.items()))
        notes.append(f"Not included, of this grid's runs: {counts} (see `python -m analysis status`).")
    if outside:
        notes.append("Ignored runs outside this table's grid: " + "; ".join(describe_cells(outside)) + ".")
    if runset.skipped:
        notes.append(f"Skipped {plural(len(runset.skipped), 'unreadable run directory', 'unreadable run directories')} "
                     "(listed on stderr).")
    return tuple(notes)


def _number(x: float, decimals: int) -> str:
    return f"{x:.{decimals}f}"


def _cell_text(cell: Cell, decimals: int, latex: bool) -> str:
    s = cell.summary
    if s.n == 0:
        return "--" if latex else "–"
    pm = _PM_LATEX if latex else _PM
    body = _number(s.mean, decimals) + ("" if math.isnan(s.std) else pm + _number(s.std, decimals))
    if latex:
        text = "$" + (rf"\mathbf{{{body}}}" if cell.bold else body) + (r"^{\dagger}" if cell.dagger else "") + "$"
    else:
        text = (f"**{body}**" if cell.bold else body) + ("†" if cell.dagger else "")
    if s.n < cell.expected:
        text += rf"\,({s.n}/{cell.expected})" if latex else f" ({s.n}/{cell.expected})"
    return text


def _paper_text(cell: Cell, decimals: int, latex: bool) -> str:
    if cell.paper is None:
        return "--" if latex else "–"
    mean, std = cell.paper
    text = _number(mean, decimals) + (_PM_LATEX if latex else _PM) + _number(std, decimals)
    if latex:
        text = f"${text}$"
    if cell.summary.n:
        delta = f"{cell.paper_delta:+.1f}"
        text += rf" ($\Delta{delta}\sigma$)" if latex else f" (Δ {delta}σ)"
    return text


def _header_and_rows(table: Table, latex: bool) -> tuple[list[str], list[list[str]]]:
    spec = table.spec
    header = ["Methods"]
    for env in spec.envs:
        header.append(env_label(env))
        if table.compare_paper:
            header.append(f"{env_label(env)} (paper)")
    rows = []
    for row in spec.rows:
        line = [row.label]
        for env in spec.envs:
            cell = table.cell(row, env)
            line.append(_cell_text(cell, spec.decimals, latex))
            if table.compare_paper:
                line.append(_paper_text(cell, spec.decimals, latex))
        rows.append(line)
    return header, rows


def to_markdown(table: Table) -> str:
    header, rows = _header_and_rows(table, latex=False)
    lines = [table.caption, "", "| " + " | ".join(header) + " |", "|" + "---|" + "---:|" * (len(header) - 1)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    if table.notes:
        lines += [""] + [f"- {note}" for note in table.notes]
    return "\n".join(lines) + "\n"


def _latex_escape(text: str) -> str:
    for char in "&%#_":
        text = text.replace(char, "\\" + char)
    return text


def to_latex(table: Table) -> str:
    """A booktabs table environment (needs \\usepackage{booktabs}); notes follow as comments."""
    header, rows = _header_and_rows(table, latex=True)
    caption = _latex_escape(table.caption).replace("±", r"$\pm$").replace("†", r"$^{\dagger}$")
    caption = caption.replace("Δ", r"$\Delta$").replace("−", "-")
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        rf"\caption{{{caption}}}",
        rf"\label{{tab:rdr-table{table.spec.number}}}",
        r"\begin{tabular}{l" + "c" * (len(header) - 1) + "}",
        r"\toprule",
        " & ".join(_latex_escape(h) for h in header) + r" \\",
        r"\midrule",
    ]
    lines += [" & ".join([_latex_escape(r[0])] + r[1:]) + r" \\" for r in rows]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    lines += [f"% {note}" for note in table.notes]
    return "\n".join(lines) + "\n"


def to_frame(table: Table) -> pd.DataFrame:
    """One row per cell (tidy), with the numbers unrounded."""
    records = []
    for row in table.spec.rows:
        for env in table.spec.envs:
            cell = table.cell(row, env)
            s = cell.summary
            record = {
                "table": table.spec.paper_id,
                "row": row.label,
                "algo": row.algo,
                "beta": row.beta,
                "n_actors": row.n_actors,
                "env": env,
                "n": s.n,
                "expected": cell.expected,
                "mean": s.mean,
                "std": s.std,
                "bold": cell.bold,
                "dagger": cell.dagger,
                "p_welch": cell.p_value,
            }
            if table.compare_paper:
                paper_mean, paper_std = cell.paper or (math.nan, math.nan)
                record |= {
                    "paper_mean": paper_mean,
                    "paper_std": paper_std,
                    "delta_paper_std": cell.paper_delta,
                }
            records.append(record)
    return pd.DataFrame.from_records(records)


def render(table: Table, fmt: str) -> str:
    if fmt == "markdown":
        return to_markdown(table)
    if fmt == "latex":
        return to_latex(table)
    if fmt == "csv":
        return to_frame(table).to_csv(index=False)
    raise ValueError(f"unknown format {fmt!r}; choose from {FORMATS}")

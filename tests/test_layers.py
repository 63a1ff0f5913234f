"""The import graph of the packages (rdr, analysis, hydra_plugins): every module sits in one layer of LAYERS,
imports only from its own layer or lower ones, and no imports form a cycle.

LAYERS is the one definition of the layering, lowest first. An entry names one module, or with ".*" a package and
every module below it; a module is placed by the longest entry that covers it, and a new module that no entry
covers makes the test fail, naming it, until it is placed. Imports under `if TYPE_CHECKING:` are not dependencies
and are left out."""

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rdr", "analysis", "hydra_plugins")

LAYERS = (
    ("foundations: config schema, run identity, sweep grids, tasks, networks, population strategies",
     ("rdr", "rdr.config", "rdr.identity", "rdr.sweep_grids", "rdr.devices", "rdr.rates", "rdr.confhelp",
      "rdr.hydra_compat", "rdr.envs.*", "rdr.nets", "rdr.regularizer", "rdr.population", "rdr.wording", "rdr.extras",
      "rdr.safeload", "rdr.run_record")),
    ("storage: the run directory and what a resume reads", ("rdr.records", "rdr.attempts", "rdr.digests",
                                                           "rdr.buffer", "rdr.checkpoint", "rdr.migrate")),
    ("analysis: reads run directories, never the training code", ("analysis.*",)),
    ("methods, and what the loop records or reports", ("rdr.algos.*", "rdr.selective", "rdr.trajectories",
                                                        "rdr.tracking", "rdr.actor_eval")),
    ("validation, and a run's parts built from its config", ("rdr.validation", "rdr.build")),
    ("the training loop", ("rdr.train", "rdr.run_progress")),
    ("the run's lifecycle: its record, signals, skip and resume, how it ended; run() conducts them",
     ("rdr.lifecycle", "rdr.attempt_record", "rdr.signals", "rdr.rerun", "rdr.outcomes")),
    ("entry points: launch, sweep, dry run, tuner, loaders, renderer",
     ("rdr.cli", "rdr.hydra_config", "rdr.hydra_errors", "rdr.plan", "rdr.plan_text", "rdr.progress", "rdr.runs",
      "rdr.render", "rdr.tune.*", "hydra_plugins.*", "analysis.cli", "analysis.__main__", "analysis.export")),
)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


def _type_checking_only(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def imports(path: Path, name: str, known: set[str]) -> set[str]:
    """The known modules that the module `name` at `path` imports, wherever in it (lazy imports count)."""
    found: set[str] = set()
    pending: list[ast.AST] = [ast.parse(path.read_text())]
    while pending:
        node = pending.pop()
        if _type_checking_only(node):
            pending.extend(node.orelse)
            continue
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: a relative import; the packages import absolutely"
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
        pending.extend(ast.iter_child_nodes(node))
    return {m for m in found if m in known and m != name}


def covers(entry: str, name: str) -> bool:
    package = entry.removesuffix(".*")
    return name == entry or (entry.endswith(".*") and (name == package or name.startswith(f"{package}.")))


def layer_of(name: str) -> int:
    best = max(((len(entry.removesuffix(".*")), i) for i, (_, entries) in enumerate(LAYERS) for entry in entries
                if covers(entry, name)), default=None)
    assert best is not None, f"{name} is in no layer of tests/test_layers.py LAYERS: place it there"
    return best[1]


def test_every_module_is_placed_in_the_table():
    for name in modules():
        layer_of(name)


@functools.cache
def graph() -> dict[str, set[str]]:
    found = modules()
    return {name: imports(path, name, set(found)) for name, path in found.items()}


def test_no_module_imports_from_a_higher_layer():
    upward = [f"{name} ({LAYERS[layer_of(name)][0].split(':')[0]}) imports {dep} "
              f"({LAYERS[layer_of(dep)][0].split(':')[0]})"
              for name, deps in sorted(graph().items()) for dep in sorted(deps) if layer_of(dep) > layer_of(name)]
    assert upward == []


def test_the_imports_form_no_cycle():
    edges = graph()
    state: dict[str, str] = {}
    cycles = []

    def visit(name: str, trail: list[str]) -> None:
        state[name] = "open"
        for dep in sorted(edges[name]):
            if state.get(dep) == "open":
                cycles.append(" -> ".join([*trail[trail.index(dep):], dep]))
            elif dep not in state:
                visit(dep, [*trail, dep])
        state[name] = "done"

    for name in sorted(edges):
        if name not in state:
            visit(name, [name])
    assert cycles == []


def test_the_lifecycle_is_what_the_entry_points_call_and_the_loop_knows_none_of_them():
    edges = graph()
    for caller in ("rdr.cli", "rdr.tune.study"):
        assert "rdr.lifecycle" in edges[caller] and "rdr.train" not in edges[caller], caller
    assert "rdr.rerun" in edges["rdr.plan"] and "rdr.train" not in edges["rdr.plan"]  # the dry run asks run()'s rule
    assert "rdr.train" not in edges["rdr.runs"]  # a finished run's parts come from rdr.build, as the loop's do

"""The import graph of the packages (rdr, analysis, hydra_plugins): every module sits in one layer of LAYERS,
imports only from its own layer or lower ones, and no imports form a cycle.

LAYERS is the one definition of the layering, lowest first. An entry names one module, or with ".*" a package and
every module below it; a module is placed by the longest entry that covers it, and a new module that no entry
covers makes the test fail, naming it, until it is placed. rdr's layers are its sub-packages: rdr/ itself holds
only __init__.py, and a new sub-package is placed as a whole. Imports under `if TYPE_CHECKING:` are not
dependencies and are left out."""

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rdr", "analysis", "hydra_plugins")

LAYERS = (
    ("foundations: the config schema and run identity, the tasks, the methods' building blocks, the wording",
     ("rdr", "rdr.config.*", "rdr.envs.*", "rdr.learning.*", "rdr.messages.*")),
    ("storage: the run directory, its record and what a resume reads", ("rdr.storage.*",)),
    ("analysis: reads run directories, never the training code", ("analysis.*",)),
    ("methods, and what the loop records or reports", ("rdr.algos.*", "rdr.recording.*")),
    ("setup: validation, and a run's parts built from its config", ("rdr.setup.*",)),
    ("the training loop", ("rdr.loop.*",)),
    ("the run's lifecycle", ("rdr.run.*",)),
    ("entry points: launch, dry run, sweep progress, tuner, renderer, the Hydra plugins, the analysis commands",
     ("rdr.commands.*", "rdr.tune.*", "hydra_plugins.*", "analysis.cli", "analysis.__main__", "analysis.export")),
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
    for caller in ("rdr.commands.launch", "rdr.tune.study"):
        assert "rdr.run.lifecycle" in edges[caller] and "rdr.loop.train" not in edges[caller], caller
    # the dry run asks run()'s rule
    assert "rdr.run.rerun" in edges["rdr.commands.plan"] and "rdr.loop.train" not in edges["rdr.commands.plan"]
    # a finished run's parts come from rdr.setup.build, as the loop's do
    assert "rdr.loop.train" not in edges["rdr.setup.loading"]


def test_rdr_is_its_sub_packages_and_each_is_placed_whole():
    loose = sorted(p.name for p in (ROOT / "rdr").glob("*.py") if p.name != "__init__.py")
    assert loose == [], f"rdr/ holds only sub-packages (the layers of LAYERS): move {loose} into one"
    entries = [entry for _, layer in LAYERS for entry in layer if entry.startswith("rdr.")]
    assert [e for e in entries if not e.endswith(".*") or e.count(".") != 2] == [], "rdr's entries are packages"


def test_no_module_of_rdr_shares_a_name_with_one_of_analysis():
    """A reader searching for `runs.py` or `trajectories.py` finds the one module they mean."""
    def names(package: str) -> set[str]:  # its modules' and sub-packages' names
        found = {p.stem for p in (ROOT / package).rglob("*.py") if p.stem not in ("__init__", "__main__")}
        return found | {p.name for p in (ROOT / package).rglob("*") if (p / "__init__.py").is_file()}

    assert names("rdr") & names("analysis") == set()

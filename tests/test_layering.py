"""The import rules of ARCHITECTURE.md, read from the source: no private name imported across
modules, no import cycle (imports inside functions count), and the layers' directions."""

import ast
from pathlib import Path

import pglab

SRC = Path(pglab.__file__).parent.parent


def modules() -> dict[str, ast.Module]:
    found = {}
    for path in SRC.joinpath("pglab").rglob("*.py"):
        name = ".".join(path.with_suffix("").relative_to(SRC).parts)
        found[name.removesuffix(".__init__")] = ast.parse(path.read_text(), str(path))
    return found


MODULES = modules()


def imports(name: str) -> list[tuple[str, str]]:
    """(module, imported name or '') of every import statement in ``name``."""
    tree = MODULES[name]
    package = name if _is_package(name) else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out += [(target, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            out += [(a.name, "") for a in node.names]
    return out


def _is_package(name: str) -> bool:
    return SRC.joinpath(*name.split("."), "__init__.py").exists()


def edges(name: str) -> set[str]:
    out = set()
    for target, what in imports(name):
        full = f"{target}.{what}" if what else target
        dep = full if full in MODULES else target
        if dep in MODULES and dep != name:
            out.add(dep)
    return out


def test_no_private_name_is_imported_from_another_module():
    private = [f"{m}: {t}.{w}" for m in MODULES for t, w in imports(m)
               if w.startswith("_") and not w.startswith("__") and t != m]
    assert not private


def test_no_import_cycle():
    graph = {m: edges(m) for m in MODULES}
    cycles, state = [], {}

    def visit(m, path):
        state[m] = "open"
        for d in sorted(graph[m]):
            if state.get(d) == "open":
                cycles.append(path[path.index(d):] + [d])
            elif d not in state:
                visit(d, path + [d])
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles


def test_the_checks_above_see_imports_inside_functions():
    # `pglab.api` imports training lazily, inside its functions only.
    assert "pglab.training.run" in edges("pglab.api")
    assert any(d.startswith("pglab.settings") for d in edges("pglab.api"))


def test_layers_point_one_way():
    def below(prefix, forbidden):
        return [(m, d) for m in MODULES if m == prefix or m.startswith(prefix + ".")
                for d in edges(m) if any(d == f or d.startswith(f + ".") for f in forbidden)]

    # Agents know nothing of loops, runners, files or the CLI; envs hold envs, not studies.
    assert not below("pglab.agents", ["pglab.training", "pglab.runner", "pglab.results",
                                      "pglab.cli", "pglab.api"])
    # (`envs.finite` wraps a `theory.mdp.FiniteMDP` as a gymnasium env: the one way down.)
    studies = [m for m in MODULES if m.startswith("pglab.theory.") and m != "pglab.theory.mdp"]
    assert not below("pglab.envs", ["pglab.training", "pglab.runner", "pglab.results",
                                    "pglab.bandit_study", "pglab.demo", *studies])
    assert not below("pglab.results", ["pglab.training.offpolicy", "pglab.training.onpolicy",
                                       "pglab.runner.backends"])

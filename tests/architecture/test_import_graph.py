"""The import graph: the four layers keep their rules, the model package's roles depend one way,
and no module imports itself through others (every import counted, lazy ones inside functions too).

Layers: ``schemas`` (the shard contract) imports no other package of the repository; ``lcps_prep``
and ``lcps_model`` import ``schemas`` and never each other; ``lcps_view`` (pictures of shards)
imports ``schemas`` only; ``cli`` composes them all. Roles inside ``lcps_model``: ``nn`` (network
parts) imports no other role; ``data`` only the network's input types; ``metrics`` nothing of the
model; ``infer`` and ``train`` the rest (``train`` validates with ``infer``'s predictor, ``infer``
loads checkpoints with ``train.checkpoint``), ``convert`` maps released weights onto ``nn``.
"""

from __future__ import annotations

import ast
import collections
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("schemas", "lcps_prep", "lcps_model", "cli", "lcps_view")
LAYERS = {  # package -> packages of the repository it may import
    "schemas": set(),
    "lcps_prep": {"schemas"},
    "lcps_view": {"schemas"},
    "lcps_model": {"schemas", "lcps_view"},
    "cli": {"schemas", "lcps_prep", "lcps_model", "lcps_view"},
}
ROLES = {  # lcps_model role -> roles it may import
    "lcps_model.config_io": set(),
    "lcps_model.nn": {"lcps_model.config_io"},
    "lcps_model.data": {"lcps_model.nn"},
    "lcps_model.metrics": set(),
    "lcps_model.convert": {"lcps_model.nn", "lcps_model.train"},
    "lcps_model.infer": {"lcps_model.nn", "lcps_model.data", "lcps_model.metrics", "lcps_model.train",
                         "lcps_model.convert"},
    "lcps_model.train": {"lcps_model.config_io", "lcps_model.nn", "lcps_model.data", "lcps_model.metrics",
                         "lcps_model.infer"},
}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            mods[name.removesuffix(".__init__")] = path
    return mods


def _graph() -> dict[str, set[str]]:
    """module -> repository modules it imports (edges to its own ancestor packages left out: importing
    a submodule always runs them first)."""
    mods = _modules()

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, set[str]] = collections.defaultdict(set)
    for module, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # ``from pkg import sub`` imports the submodule; ``from mod import name`` the module
                names = [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for name in names:
                target = resolve(name)
                if target and target != module and not module.startswith(target + "."):
                    edges[module].add(target)
    return edges


def _role(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "lcps_model" and len(parts) > 1 else parts[0]


def test_layers_keep_their_rules():
    bad = sorted(f"{a} imports {b}" for a, targets in _graph().items() for b in targets
                 if b.split(".")[0] != a.split(".")[0] and b.split(".")[0] not in LAYERS[a.split(".")[0]])
    assert bad == []


def test_model_roles_depend_one_way():
    edges = _graph()
    assert {"lcps_model.nn.network", "lcps_model.infer.predictor", "lcps_model.train.loop"} <= set(_modules())
    bad = sorted(f"{a} imports {b}" for a, targets in edges.items() if a.startswith("lcps_model.")
                 for b in targets if b.startswith("lcps_model.") and _role(b) != _role(a)
                 and _role(b) not in ROLES[_role(a)])
    assert bad == []


def test_import_graph_is_acyclic():
    edges = _graph()
    # the graph is really read: training validates through the predictor, which loads checkpoints
    assert "lcps_model.infer.evaluate" in edges["lcps_model.train.loop"]
    assert "lcps_model.train.checkpoint" in edges["lcps_model.infer.predictor"]
    assert sum(map(len, edges.values())) > 300
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(edges.get(module, ())):
            if state.get(target) == 1:
                cycles.append(path[path.index(target):] + [target] if target in path else [module, target])
            elif target not in state:
                visit(target, path + [target])
        state[module] = 2

    for module in sorted(_modules()):
        if module not in state:
            visit(module, [module])
    assert cycles == [], [" -> ".join(c) for c in cycles[:10]]

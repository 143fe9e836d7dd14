"""The import graph of the whole tree, read from the source (AST), obeys the layering:

core (gpp)  <-  wire (fleet_wire)  <-  roles (actors, learner_service, operator_console)
                                   <-  launcher (fleet)  <-  entry point (cli)

- the core imports no transport or UI module and no other top-level package;
- the three roles never import each other: they meet only on fleet_wire;
- the launcher reaches a role only through the role's package (its public entry point);
- nothing imports the entry point (it wires the others; nobody wires it);
- nothing imports a private name (``_x``) or private module across top-level packages.

Lazy imports inside functions count the same as top-level ones.
"""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("gpp", "fleet_wire", "actors", "learner_service", "operator_console", "fleet", "cli")
ROLES = {"actors", "learner_service", "operator_console"}
TRANSPORT_OR_UI = {"zenoh", "rerun", "msgpack", "curses"}

# Deliberate exceptions; the last test fails once one is no longer needed.
ALLOWANCES = {
    # `python -m gpp.cli` keeps working for scripts written before the entry point moved;
    # the shim imports the entry point only when run as __main__.
    ("gpp/cli.py", "cli.main"): "compatibility shim for `python -m gpp.cli`",
}
# Violations in code another change is already removing (not checked for staleness, so
# that the list does not break when that change lands first); delete each entry with it.
PENDING = {
    # fetch_latest moves from actors.actor to fleet_wire.adapters (issue 8, wire owner).
    ("operator_console/scripted.py", "actors.actor"): "fetch_latest moves to fleet_wire",
}


def production_files():
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix()


def module_of(rel: str) -> str:
    parts = rel[: -len(".py")].split("/")
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(rel: str):
    """(imported module, imported names) for every import statement of one file."""
    tree = ast.parse((ROOT / rel).read_text())
    package = module_of(rel) if rel.endswith("__init__.py") else module_of(rel).rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            yield module, [a.name for a in node.names]


def edges():
    for rel in production_files():
        for module, names in imports(rel):
            yield rel, module, names


def violations():
    found = []
    for rel, module, names in edges():
        src, dst = rel.split("/")[0], module.split(".")[0]
        why = None
        if src == "gpp" and dst in TRANSPORT_OR_UI:
            why = "the core imports transport or UI"
        elif src == "gpp" and dst in PACKAGES and dst != "gpp":
            why = "the core imports another top-level package"
        elif src == "fleet_wire" and dst in PACKAGES and dst not in ("gpp", "fleet_wire"):
            why = "the wire imports a role"
        elif src in ROLES and dst in ROLES and src != dst:
            why = "roles meet only on fleet_wire"
        elif src in ROLES | {"fleet_wire", "gpp"} and dst in ("fleet", "cli"):
            why = "a lower layer imports the launcher or the entry point"
        elif src == "fleet" and dst in ROLES and module != dst:
            why = "the launcher reaches a role only through its package"
        elif src != "cli" and dst == "cli":
            why = "nothing imports the entry point"
        elif dst in PACKAGES and dst != src:
            private = [p for p in module.split(".") if p.startswith("_") and p != "__init__"]
            private += [n for n in names if n.startswith("_") and not n.endswith("__")]
            if private:
                why = f"private {private} imported across packages"
        if why:
            found.append((rel, module, why))
    return found


def test_the_import_graph_obeys_the_layering():
    bad = [
        f"{rel}: {module} ({why})"
        for rel, module, why in violations()
        if (rel, module) not in ALLOWANCES | PENDING
    ]
    assert bad == []


def test_the_entry_point_imports_each_subcommand_explicitly():
    """No subcommand is looked up by string, so none can silently go missing."""
    for rel in production_files():
        if rel.startswith("cli/"):
            text = (ROOT / rel).read_text()
            assert "import_module" not in text and "__import__" not in text, rel


def test_every_allowance_is_still_needed():
    needed = {(rel, module) for rel, module, _ in violations()}
    assert set(ALLOWANCES) <= needed, set(ALLOWANCES) - needed
